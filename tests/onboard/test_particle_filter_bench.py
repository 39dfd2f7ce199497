"""`python -m pipelines.bench.loc --quick` writes its JSON and figures."""
import json
from dataclasses import replace

from pipelines.bench import loc


def test_quick_benchmark_writes_json_and_pngs(tmp_path, capsys):
    out = tmp_path / "loc.json"
    assert loc.main(["--quick", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["scenarios"]) == {"paper", "hard", "prior30"}
    for s in res["scenarios"].values():
        for k in ("pf", "gm"):
            assert s[k]["final_err_median_m"] < 5.0
    assert res["speed"]["pf_step_ms_median"] > 0 and len(res["targets"]) >= 8
    assert (tmp_path / "loc_error_paper.png").stat().st_size > 10_000
    assert (tmp_path / "loc_traverse_paper.png").stat().st_size > 10_000
    assert "targets:" in capsys.readouterr().out


def test_worker_processes_do_not_change_the_runs():
    sc = loc.Scenario("tiny", replace(loc.PAPER, length_m=20.0), 2, "tiny")
    one, two = loc.run_many(sc, 1000, 1), loc.run_many(sc, 1000, 2)
    assert [r.seed for r in two] == [1000, 1001]
    for a, b in zip(one, two):
        assert a.tracks["pf"].err_m == b.tracks["pf"].err_m and a.tracks["gm"].err_m == b.tracks["gm"].err_m
