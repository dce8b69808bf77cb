"""The GPU check (`make gpu-check`, bench/gpu.sh) end to end on this machine: a dry run runs every step's real
command line with the tiny model, skips what needs CUDA and says so in its report."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def gpu_check(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(ROOT / "bench" / "gpu.sh"), "--python", sys.executable, *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(900)
def test_a_dry_run_goes_end_to_end_and_says_what_it_skipped(tmp_path: Path) -> None:
    report = tmp_path / "report.md"
    res = gpu_check("--dry-run", "--out", str(report), "--budget", "600", "--wheels", str(tmp_path / "none"),
                    timeout=840)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    text = report.read_text()
    assert text.startswith("# GPU check (dry run)")
    rows = dict(re.findall(r"^\| ([^|]+?) \| ([^|]+?) \| \d+ \|$", text, re.M))
    assert rows["GPU tests (pytest -m gpu)"].startswith("passed: ") and "skipped" in rows["GPU tests (pytest -m gpu)"]
    assert rows["capture overhead, fp16 (bench/capture.py)"] == "passed"
    assert rows["serving, PACA_COMPILE off (bench/serving.py)"] == "passed"
    assert rows["serving, PACA_COMPILE on (bench/serving.py --compile)"].startswith("skipped (dry run: needs CUDA")
    assert re.search(r"^\| 3dof \| 1 \| batched \(max batch \d+\) \| off \| [\d.]+ \| [\d.]+ s \|", text, re.M), text
    assert "time ratio" in text  # capture.py's figures reached the report
    assert "install: none: no " in text  # no wheels folder: the dry run says it used the interpreter as it is


def test_without_a_card_it_refuses_unless_dry(tmp_path: Path) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a card: the refusal is for machines without one")
    res = gpu_check("--out", str(tmp_path / "report.md"))
    assert res.returncode == 2 and "no CUDA device" in res.stderr and "--dry-run" in res.stderr, res.stderr
    assert not (tmp_path / "report.md").exists()
    res = gpu_check("--bogus")
    assert res.returncode == 2 and "unknown option --bogus" in res.stderr
