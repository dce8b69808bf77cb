"""The GPU check: every GPU test and GPU benchmark of the project on one CUDA machine, one report, one budget.

    python bench/gpu.py [--out out/gpu-check/report.md] [--budget 480] [--dry-run]

Run by `bench/gpu.sh` (`make gpu-check`), which first installs the project's wheels from a local folder. The
steps, in order, each given what is left of the budget (8 minutes by default):

1. `pytest -m gpu`: fp16, channels_last, SDPA, batched equals alone, torch.compile with capture;
2. capture overhead, fp16: `bench/capture.py --model sd15-random --size 512`;
3. the serving table, PACA_COMPILE off: `bench/serving.py --model sd15-random --size 512`, 1, 2, 4 and 8
   plans at once, 3-DoF and 6-DoF, the serial engine beside the batched one (its 1-plan rows are one 3-DoF
   and one 6-DoF plan's seconds);
4. the same table with PACA_COMPILE on (`--compile`), the batched engine.

`--dry-run` runs the same steps on whatever machine this is with the tiny model at 64 px and a few steps,
so that every command line and the report are exercised without a card; what needs CUDA (the fp16 figures,
torch.compile) is skipped and the report says so. Its figures mean nothing.

The report (Markdown): the machine, each step's status and seconds, a sizing table parsed from the serving
rows (plans per minute, latency and peak GPU memory per number of plans at once: docs/deploy.md's sizing
table takes its figures from it), then each step's command and the end of its output.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TAIL_LINES = 80


@dataclass
class Step:
    name: str
    command: list[str]
    share: float  # of the whole budget, at most; what an earlier step leaves is passed on
    needs_cuda: bool = False  # skipped in a dry run
    why_skipped: str = ""
    status: str = "not run"
    seconds: float = 0.0
    output: str = ""
    extra: dict = field(default_factory=dict)


def steps(python: str, dry: bool) -> list[Step]:
    if dry:  # the same scripts and flags, the tiny model, one engine: seconds each
        model = ["--model", "tiny", "--device", "cpu", "--size", "64", "--steps", "2"]
        serving = [*model, "--concurrency", "1", "--modes", "3dof", "--robots", "", "--engines", "batched",
                   "--sweep-repeats", "0", "--base-port", "18700"]
        capture = [*model, "--repeats", "1"]
    else:
        model = ["--model", "sd15-random", "--device", "cuda", "--size", "512"]
        serving = [*model, "--concurrency", "1,2,4,8", "--modes", "3dof,6dof", "--robots", "", "--sweep-repeats",
                   "5", "--base-port", "18700"]
        capture = [*model, "--repeats", "3"]
    return [
        Step("GPU tests (pytest -m gpu)", [python, "-m", "pytest", "-m", "gpu", "-q", "-p", "no:cacheprovider",
                                           "--disable-warnings", "--timeout", "300", "tests"], 0.15),
        Step("capture overhead, fp16 (bench/capture.py)", [python, "bench/capture.py", *capture], 0.15),
        Step("serving, PACA_COMPILE off (bench/serving.py)", [python, "bench/serving.py", *serving], 0.45),
        Step("serving, PACA_COMPILE on (bench/serving.py --compile)",
             [python, "bench/serving.py", *serving, "--engines", "batched", "--compile", "--sweep-repeats", "0",
              "--base-port", "18800"], 0.25, needs_cuda=True,
             why_skipped="needs CUDA: torch.compile's figures are the card's"),
    ]


def cuda_info(python: str) -> tuple[bool, str]:
    probe = ("import torch; c = torch.cuda.is_available(); "
             "print(c); print(torch.__version__, torch.version.cuda or 'no CUDA build'); "
             "print(torch.cuda.get_device_name() if c else 'no CUDA device'); "
             "print(round(torch.cuda.get_device_properties(0).total_memory / 2**30, 1) if c else '-')")
    res = subprocess.run([python, "-c", probe], capture_output=True, text=True, timeout=120)
    if res.returncode != 0:
        return False, f"torch does not import in {python}: {res.stderr.strip()[-300:]}"
    available, versions, name, memory = res.stdout.split("\n")[:4]
    return available == "True", f"torch {versions}; {name}" + (f", {memory} GiB" if memory != "-" else "")


def run(step: Step, seconds: float) -> None:
    env = os.environ | {"PYTHONUNBUFFERED": "1", "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    env = {k: v for k, v in env.items() if not k.startswith("PACA_")}  # the defaults, as the report says
    t0 = time.monotonic()
    try:
        res = subprocess.run(step.command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=seconds)
        step.status = "passed" if res.returncode == 0 else f"failed (exit {res.returncode})"
        step.output = res.stdout + ("\n" + res.stderr if res.stderr else "")
        summary = re.findall(r"^=*\s*(\d+ (?:passed|skipped|failed|deselected).*?)\s*=*$", step.output, re.M)
        if "pytest" in step.command and summary:
            step.status += f": {summary[-1]}"
    except subprocess.TimeoutExpired as exc:
        step.status = f"stopped at its {seconds:.0f} s share of the budget"
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
        err = exc.stderr.decode() if isinstance(exc.stderr, bytes) else exc.stderr or ""
        step.output = out + ("\n" + err if err else "")
    step.seconds = time.monotonic() - t0


ROW = re.compile(r"^(?P<mode>[36]dof) N=(?P<n>\d+) (?P<engine>\w+) \(max batch (?P<batch>\d+)\): +(?P<rate>[\d.]+) "
                 r"plans/min +p50 +(?P<p50>[\d.]+) s +p99 +(?P<p99>[\d.]+) s +rows/call +(?P<rows>[\d.]+) +peak +"
                 r"(?P<peak>[\d.]+) MiB", re.M)


def sizing(results: list[Step]) -> list[str]:
    """The serving rows as docs/deploy.md's sizing table has them."""
    lines = ["| mode | plans at once | engine | compile | plans/min | p50 | p99 | peak memory |",
             "|---|---|---|---|---|---|---|---|"]
    for step in results:
        if "bench/serving.py" not in step.command:
            continue
        compiled = "on" if "--compile" in step.command else "off"
        for m in ROW.finditer(step.output):
            lines.append(f"| {m['mode']} | {m['n']} | {m['engine']} (max batch {m['batch']}) | {compiled} "
                         f"| {m['rate']} | {m['p50']} s | {m['p99']} s | {float(m['peak']):.0f} MiB |")
    return lines if len(lines) > 2 else []


def report(results: list[Step], *, dry: bool, machine: str, budget: float, note: str, started: float) -> str:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    out = [f"# GPU check{' (dry run)' if dry else ''}", "",
           f"- date: {now}",
           f"- machine: {platform.node()}, {platform.machine()}, {os.cpu_count()} CPUs, Python "
           f"{platform.python_version()}; {machine}",
           f"- budget: {budget:.0f} s; used {time.monotonic() - started:.0f} s",
           f"- install: {note}" if note else "- install: (not said)",
           f"- command: `{' '.join(shlex.quote(a) for a in sys.argv)}`", ""]
    if dry:
        out += ["A dry run: the tiny model at 64 px on this machine's CPU, so that every step's command line and "
                "this report are exercised; its figures mean nothing. Steps that need CUDA are skipped and say "
                "so; without a card, every GPU test skips itself.", ""]
    out += ["| step | status | seconds |", "|---|---|---|"]
    out += [f"| {s.name} | {s.status} | {s.seconds:.0f} |" for s in results]
    table = sizing(results)
    if table:
        out += ["", "## Sizing", "", "From the serving steps' rows (N plans sent at once, `goal_attempts` 1, the "
                "steps of their command; peak memory is the CUDA allocator's peak on a card, the process's resident "
                "set on a CPU):", "", *table]
    for s in results:
        tail = "\n".join(s.output.rstrip().splitlines()[-TAIL_LINES:])
        out += ["", f"## {s.name}", "", f"`{' '.join(shlex.quote(a) for a in s.command)}`: {s.status}", ""]
        if tail:
            out += ["```text", tail, "```"]
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "out" / "gpu-check" / "report.md"))
    ap.add_argument("--budget", type=float, default=480.0, help="seconds for every step together")
    ap.add_argument("--dry-run", action="store_true", help="no card: the tiny model, CUDA steps skipped")
    ap.add_argument("--python", default=sys.executable, help="the interpreter with torch and the project's wheels")
    ap.add_argument("--install-note", default="", help="what bench/gpu.sh installed, for the report")
    args = ap.parse_args()
    started = time.monotonic()
    cuda, machine = cuda_info(args.python)
    if not cuda and not args.dry_run:
        print(f"no CUDA device ({machine}): run on a machine with a card, or give --dry-run", file=sys.stderr)
        return 2
    plan = steps(args.python, args.dry_run)
    for i, step in enumerate(plan):
        left = args.budget - (time.monotonic() - started)
        if args.dry_run and step.needs_cuda:
            step.status = f"skipped (dry run: {step.why_skipped})"
        elif left < 10:
            step.status = "not run: the budget was spent"
        else:
            later = sum(s.share for s in plan[i + 1:] if not (args.dry_run and s.needs_cuda))
            share = max(step.share * args.budget, left - later * args.budget)  # unused time passes on
            print(f"gpu check: {step.name} (up to {min(share, left):.0f} s)", flush=True)
            run(step, min(share, left))
        print(f"gpu check: {step.name}: {step.status}", flush=True)
    text = report(plan, dry=args.dry_run, machine=machine, budget=args.budget, note=args.install_note,
                  started=started)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"gpu check: report written to {out}", flush=True)
    return 0 if all(s.status.startswith(("passed", "skipped")) for s in plan) else 1


if __name__ == "__main__":
    raise SystemExit(main())
