import importlib
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
bench = importlib.import_module("bench_unet_b1")


def test_parse_variant_reads_and_checks_the_layout():
    assert bench.parse_variant("matmul:xla@25") == ("matmul", "xla", 25)
    assert bench.parse_variant("shift:matmul@1") == ("shift", "matmul", 1)
    for bad in ("matmul:xla", "matmul@25", "fft:xla@25", "matmul:cudnn@25", "matmul:xla@0", "matmul:xla@x"):
        with pytest.raises(ValueError, match="variant"):
            bench.parse_variant(bad)


@pytest.mark.slow
def test_layouts_sample_the_same_chunk(tmp_path, monkeypatch):
    out = tmp_path / "b1.json"
    argv = ["bench_unet_b1.py", "--quick", "--iters", "1", "--variants", "matmul:xla@1,matmul:matmul@2"]
    monkeypatch.setattr(sys, "argv", [*argv, "--out", str(out)])
    bench.main()
    rows = json.loads(out.read_text())["results"]
    assert [r["variant"] for r in rows] == ["matmul:xla@1", "matmul:matmul@2"]
    assert rows[0]["max_abs_diff_from_first"] == 0.0
    # fp32 on the CPU: another resampling layout and unroll change only the float rounding
    assert rows[1]["max_abs_diff_from_first"] < 1e-6  # 0.0 on the 2-core CPU
    assert all(r["ms"] > 0 for r in rows)
