import pytest
import toy_stages

from conftest import compose
from mbgen.pipeline import run_pipeline
from mbgen.report import ablation_table, appendix_b_table, collect, main, varying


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


def test_report_finds_what_varies_and_says_how_to_remake_it(monkeypatch, tmp_path, capsys):
    toy_stages.register(monkeypatch)
    for seed in (1, 2):
        cfg = compose(["stages=[producer,consumer]", "progress=false", f"seed={seed}", "tracking.study=toy"], work_dir=tmp_path)
        run_pipeline(cfg, tmp_path / f"run{seed}")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    df = collect(uri, "toy")
    # the seed and every key it sets split the runs alike: the seed stands for them
    assert varying(df) == ["seed"]
    # two runs of one data set: no Appendix B (one column per data set), the table of what varies
    main(["--uri", uri, "--study", "toy", "--metrics", "consumer/sum"])
    text = capsys.readouterr().out
    assert text.splitlines()[:4] == ["| seed | consumer/sum |", "|---|---|", "| 1 | 6 |", "| 2 | 10 |"]
    command = text.split(" with `")[-1].rstrip().rstrip("`.")
    assert command == f"python -m mbgen.report --uri {uri} --study toy --metrics consumer/sum"
    main(command.split()[3:])
    assert capsys.readouterr().out.splitlines()[:4] == text.splitlines()[:4]
    with pytest.raises(ValueError, match="cobble_20 has several runs here; name the params that differ with --vary"):
        appendix_b_table(df.assign(**{"param:data.name": ["cobble_20", "cobble_20"]}))
    with pytest.raises(ValueError, match="no finished runs with sweep_id = 'nope'"):
        collect(uri, sweep_id="nope")
