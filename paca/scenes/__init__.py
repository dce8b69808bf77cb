"""Deterministic synthetic tabletop scenes: the stand-in for a real RGBD frame, its goal, and a sim robot."""

from paca.scenes.camera import Camera, look_at, oblique_camera, rigid_inverse, top_down_camera
from paca.scenes.noise import DepthNoise
from paca.scenes.objects import COLOURS, KINDS, SETS, Primitive, SceneObject, build_object, planar_matrix
from paca.scenes.render import BACKGROUND_ID, TABLE_ID, Render, render
from paca.scenes.scene import (
    GroundTruth,
    InstancePose,
    PlanarMove,
    Scene,
    apply_camera_transform,
    instance_at,
    make_goal_pair,
    make_scene,
    move_instance,
    objects_in_place,
    pick_and_place,
    place_instance,
    prompt_for,
    render_scene,
    visibility,
)

__all__ = [
    "BACKGROUND_ID",
    "COLOURS",
    "KINDS",
    "SETS",
    "TABLE_ID",
    "Camera",
    "DepthNoise",
    "GroundTruth",
    "InstancePose",
    "PlanarMove",
    "Primitive",
    "Render",
    "Scene",
    "SceneObject",
    "apply_camera_transform",
    "build_object",
    "instance_at",
    "look_at",
    "make_goal_pair",
    "make_scene",
    "move_instance",
    "objects_in_place",
    "oblique_camera",
    "pick_and_place",
    "place_instance",
    "planar_matrix",
    "prompt_for",
    "render",
    "render_scene",
    "rigid_inverse",
    "top_down_camera",
    "visibility",
]
