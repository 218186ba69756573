"""The benchmark script runs end to end on the CPU and writes its table (numbers are not asserted here)."""

import json

from balance import bench


def test_bench_writes_table(tmp_path, capsys):
    out_json, out_md = tmp_path / "b.json", tmp_path / "b.md"
    assert bench.main(["--worlds", "2", "--substeps", "2", "--env", "--steps", "3", "--warmup", "1", "--device",
                       "cpu", "--json", str(out_json), "--md", str(out_md)]) == 0
    rows = json.loads(out_json.read_text())
    assert [r["kind"] for r in rows] == ["physics", "env (PLS-R)"]
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows)
    assert "| physics | 2 | 2 |" in out_md.read_text()
