import json

from apps.demo import run_demo
from paca.models import ModelSpec


def test_demo_writes_pictures_and_plans(tmp_path):
    summary = run_demo(tmp_path, ModelSpec(device="cpu"), size=64, steps=4)
    for mode in ("3dof", "6dof"):
        d = tmp_path / mode
        names = {p.name for p in d.iterdir()}
        assert {"real.png", "goal.png", "reconstruction.png", "plan.json",
                "attention_goal_apple.png", "attention_real_plate.png"} <= names
        plan = json.loads((d / "plan.json").read_text())
        assert ("objects" in plan) != ("error" in plan)  # a plan, or the matcher's reason for none
        assert summary["modes"][mode]["psnr"] > 0
    assert "line_map.png" in {p.name for p in (tmp_path / "6dof").iterdir()}
    assert json.loads((tmp_path / "summary.json").read_text())["model"]["model"] == "toy"
