# Every path the project uses comes from here.
# the folder mbgen was started in
work_dir: ${hydra:runtime.cwd}
# where run folders (and sweeps) go; keep in step with hydra.run.dir / hydra.sweep.dir in config.yaml
output_dir: ${paths.work_dir}/outputs
# the real data sets shipped beside the project (../shared/data); MBGEN_DATA overrides
shared_data: ${oc.env:MBGEN_DATA,${paths.work_dir}/../shared/data}
