"""The committed protobuf code is what `scripts/gen-proto.sh` makes from `proto/paca.proto` now."""

import os
import subprocess
import sys
from pathlib import Path

from proto import paca_pb2 as pb

ROOT = Path(__file__).resolve().parents[1]


def test_generated_code_is_fresh(tmp_path):
    subprocess.run(["bash", "scripts/gen-proto.sh", str(tmp_path)], cwd=ROOT, check=True,
                   env=os.environ | {"PYTHON": sys.executable})
    for name in ("paca_pb2.py", "paca_pb2.pyi"):
        fresh = (tmp_path / name).read_text()
        assert fresh == (ROOT / "proto" / name).read_text(), f"proto/{name} is stale: run scripts/gen-proto.sh"


def test_messages_round_trip_and_follow_foxglove_names():
    frame = pb.RGBDFrame(robot_id="r1", sequence=7, frame_id="camera",
                         color=pb.CompressedImage(format="png", data=b"\x89PNG"),
                         calibration=pb.CameraCalibration(width=64, height=48, K=[50, 0, 32, 0, 50, 24, 0, 0, 1]))
    back = pb.RGBDFrame.FromString(frame.SerializeToString())
    assert back == frame and list(back.calibration.K)[2] == 32
    assert {f.name for f in pb.CompressedImage.DESCRIPTOR.fields} == {"timestamp", "frame_id", "data", "format"}
    assert {f.name for f in pb.Pose.DESCRIPTOR.fields} == {"position", "orientation"}
    assert pb.State.Name(pb.STATE_DONE) == "STATE_DONE"
