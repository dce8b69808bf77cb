"""Run a script with only the robot contract importable: the model stack and PACA's own code refused.

A robot-side developer has protobuf, zenoh and numpy, and the generated module of paca.proto; of `proto`, only
the package and `proto.paca_pb2` may be imported. `python -c GUARD + ...` refuses the rest at import time.
"""

MODEL_STACK = ("torch", "transformers", "diffusers", "cv2", "open3d", "PIL", "scipy", "paca", "services", "apps",
               "fastapi", "httpx", "rosbags", "pydantic")
GUARD = f"""
import importlib.abc, runpy, sys
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        top = name.split(".")[0]
        if top in {MODEL_STACK!r} or (top == "proto" and name not in ("proto", "proto.paca_pb2")):
            raise ImportError(f"{{name}}: the minimal client must need the contract alone")
sys.meta_path.insert(0, Refuse())
"""
# `python -c CONTRACT_ONLY script.py args...`: the script as __main__, with its own argv
CONTRACT_ONLY = GUARD + """
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""
