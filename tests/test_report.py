import pytest
import toy_stages

from conftest import compose
from mbgen.pipeline import run_pipeline
import pandas as pd

from mbgen.report import (ablation_table, appendix_b_table, collect, ks_w1_table, main, runs_table, study_tables,
                          varying)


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
    # a data set's key that follows from its name (a path only the scanned data set has) is not another
    # way of splitting the runs; another group's param that follows from the name still is
    four = pd.DataFrame({"param:data.name": ["a", "a", "b", "c"], "param:seed": ["0", "1", "0", "0"],
                         "param:data.path": ["None", "None", "None", "/scans"], "param:train.steps": ["1", "2", "1", "1"]})
    assert varying(four) == ["data.name", "seed"]
    assert varying(four.assign(**{"param:generate.count": ["5", "5", "5", "9"]})) == ["data.name", "seed", "generate.count"]
    # two runs of one data set: no Appendix B (one column per data set), the table of what varies
    main(["--uri", uri, "--study", "toy", "--metrics", "consumer/sum"])
    text = capsys.readouterr().out
    assert text.splitlines()[:4] == ["| seed | consumer/sum |", "|---|---|", "| 1 | 6 |", "| 2 | 10 |"]
    command = text.split(" with `")[-1].rstrip().rstrip("`.")
    assert command == f"python -m mbgen.report --uri {uri} --study toy --metrics consumer/sum"
    main(command.split()[3:])
    assert capsys.readouterr().out.splitlines()[:4] == text.splitlines()[:4]
    with pytest.raises(ValueError, match="no finished runs with sweep_id = 'nope'"):
        collect(uri, sweep_id="nope")


def _seeded_runs() -> pd.DataFrame:
    """cobble_20 with seeds 0-2 and ottawa_10 with seed 0, as collect() returns them (known answers)."""
    rows = []
    for d, seed, phi_mean, phi_std, ks_p, w1 in [
        ("cobble_20", 2, 0.03, 0.01, 0.2, 0.3), ("cobble_20", 0, 0.01, 0.01, 0.5, 0.1),
        ("cobble_20", 1, 0.02, 0.04, 0.01, 0.2), ("ottawa_10", 0, 0.005, 0.02, 0.9, 0.05),
    ]:
        rows.append({
            "param:data.name": d, "param:seed": str(seed), "param:data.seed": str(seed), "param:train.steps": "20000",
            "param:generate.count": "1000", "param:run_dir": f"outputs/{d}{seed}",
            "evaluate/phi/mean_err": phi_mean, "evaluate/phi/std_err": phi_std,
            "evaluate/phi/ks_p": ks_p, "evaluate/phi/w1": w1,
            "generate/clones": 1000.0, "generate/sampled": 1100.0 + seed, "generate/rejected_pieces": 40.0,
            "generate/rejected_copies": 60.0 + seed, "generate/rejected_empty": 0.0, "generate/acceptance_rate": 1000 / 1100,
            "evaluate/novelty/copying": 0.0, "train/kl": 3.04, "train/active_units": 64.0,
            "prior_check/collapse": float(d == "ottawa_10"), "prior_check/location_mismatch": 0.0,
            "prior_check/scale_mismatch": 0.0, "prior_check/not_converged": 0.0,
        })
    return pd.DataFrame(rows)


def test_appendix_b_gives_mean_and_sd_over_seeds():
    df = _seeded_runs()
    b = appendix_b_table(df).splitlines()
    # the paper's order (ottawa_10 before cobble_20), the count of seeds in the header
    assert b[0] == "| feature | error | ottawa_10 ours | ottawa_10 paper | cobble_20 ours (3 seeds) | cobble_20 paper |"
    # phi mean errors 1, 2, 3 % over the seeds: 2.00 ± 1.00 (sd with ddof = 1); std 1, 1, 4 %: 2.00 ± 1.73
    assert "| phi | mean | 0.50 | 1.09 | 2.00 ± 1.00 | 0.92 |" in b
    assert f"| phi | std | 2.00 | 3.77 | 2.00 ± {100 * pd.Series([0.01, 0.01, 0.04]).std():.2f} | 4.45 |" in b
    # features no run logged: dashes; the count of cells below the paper's counts only cells measured
    assert "| C | mean | – | 0.10 | – | 0.25 |" in b
    assert b[-1] == "Ours (mean over seeds) below the paper's error in: ottawa_10 2 of 2; cobble_20 1 of 2 reported cells."
    # runs of one data set that differ in more than the seed are not repeats
    with pytest.raises(ValueError, match="cobble_20 has several runs here that differ in train.beta"):
        appendix_b_table(df.assign(**{"param:train.beta": ["1", "1", "2", "1"]}))


def test_ks_w1_table_gives_min_and_median_p_and_w1_over_seeds():
    t = ks_w1_table(_seeded_runs()).splitlines()
    assert t[0].startswith("| feature | ottawa_10 KS p min | ottawa_10 KS p median | ottawa_10 W1 | cobble_20 KS p min")
    assert "| phi | 0.9 | 0.9 | 0.050 | 0.01 | 0.2 | 0.200 ± 0.100 |" in t
    assert t[-1] == "Features whose KS test rejects at p < 0.05 in at least one seed: ottawa_10: none; cobble_20: phi."


def test_runs_table_has_one_row_per_seed_and_the_prior_verdict():
    t = runs_table(_seeded_runs()).splitlines()
    assert len(t) == 2 + 4
    # sorted by data set (paper's order), then by seed
    assert t[2] == ("| ottawa_10 | 0 | – | 1000 / 1000 | 1100 | 40 / 60 / 0 | 0.909 | – / – | no | – "
                    "| 3.0 / 64 | **collapse** |")
    assert [row.split(" | ")[1] for row in t[3:]] == ["0", "1", "2"]
    assert t[4].startswith("| cobble_20 | 1 | ") and "| 40 / 61 / 0 |" in t[4] and t[4].endswith("| pass |")


def test_report_main_writes_the_study_tables_for_seeded_runs(monkeypatch, tmp_path, capsys):
    import mbgen.report as report

    monkeypatch.setattr(report, "collect", lambda *a, **k: _seeded_runs())
    out = tmp_path / "RESULTS.md"
    main(["--study", "paper_datasets", "--out", str(out)])
    text = out.read_text()
    assert text.startswith(study_tables(_seeded_runs()))
    assert "## KS p-values and W1" in text and "--out " + str(out) in text


def test_provenance_names_the_commits_in_the_order_the_runs_started():
    import pandas as pd

    from mbgen.report import provenance

    df = pd.DataFrame({"tag:git_commit": ["ebe504a1234", "ebe504a1234", "b5a824c9876"]})
    text = provenance("sqlite:///x.db", "paper_datasets", df)
    assert "code at commit ebe504a, b5a824c;" in text
    # a dirty checkout stays told apart from its commit, and an unknown one is not cut to "unknow"
    df = pd.DataFrame({"tag:git_commit": ["ebe504a1234", "ebe504a1234-dirty", "unknown"]})
    assert "code at commit ebe504a, ebe504a-dirty, unknown;" in provenance("sqlite:///x.db", "s", df)
