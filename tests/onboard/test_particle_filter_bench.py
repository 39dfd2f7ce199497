"""`python -m pipelines.bench.loc --quick` writes its JSON and figures."""
import json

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
