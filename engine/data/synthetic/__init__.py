"""Synthetic RGB-D scenes: a procedural furnished room, ray-cast along a camera path, written in a real format.

scene.py builds the room mesh, texture.py its procedural colour, trajectory.py the camera paths,
render.py casts the rays, noise.py is the depth sensor model of the `practical` kind, and generate.py
puts them together and writes Replica or NeuralRGBD layouts that the ordinary readers open.
"""

from engine.data.synthetic.generate import (
    FORMATS,
    KINDS,
    SyntheticSequence,
    camera_intrinsics,
    generate_scene,
    synthesize,
)

__all__ = ["FORMATS", "KINDS", "SyntheticSequence", "camera_intrinsics", "generate_scene", "synthesize"]
