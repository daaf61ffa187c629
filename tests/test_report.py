import toy_stages

from conftest import compose
from mbgen.pipeline import run_pipeline
from mbgen.report import ablation_table, appendix_b_table, collect


def test_report_reads_runs_back(monkeypatch, tmp_path):
    toy_stages.register(monkeypatch)
    for seed in (1, 2):
        cfg = compose(
            ["stages=[producer,consumer]", "progress=false", f"seed={seed}", "+tracking.tags.study=toy"], work_dir=tmp_path
        )
        run_pipeline(cfg, tmp_path / f"run{seed}")
    # a run of another study is not picked up
    run_pipeline(compose(["stages=[producer]", "progress=false"], work_dir=tmp_path), tmp_path / "other")
    df = collect(f"sqlite:///{tmp_path / 'mlflow.db'}", "toy")
    assert sorted(df["consumer/sum"]) == [6.0, 10.0]
    table = ablation_table(df, ["seed"], ["consumer/sum"])
    assert table.splitlines()[2] == "| 1 | 6 |" and table.splitlines()[3] == "| 2 | 10 |"
    b = appendix_b_table(df.assign(**{"param:data.name": ["ottawa_10", "cobble_20"], "evaluate/phi/mean_err": [0.0123, 0.05]}))
    assert "| phi | mean | 1.23 | 1.09 | 5.00 | 0.92 |" in b
