"""A robot with physics: UFactory's xArm 6 from pybullet_data at the toy world's table, in pybullet.

`world.py` the table and its objects as rigid bodies (the toy world's kinds, sizes, colours and seeded
layouts) and the CPU renderer; `arm.py` the arm, its suction cup or parallel gripper, and IK; `camera.py`
the RealSense D405-like wrist camera; `robot.py` the body that looks from its observation pose and
carries out plans; `video.py` the task's video. `paca sim-robot --physics` puts it on the wire.
"""
