"""The road world: procedural roads, a camera, a renderer, a human-like driver, ground-truth labels.

Conventions: curvature (the steering label) is 1/r in 1/m, positive turns left; lateral offsets
are metres, positive to the left of the lane centre; road coordinates are s (metres along the lane
centre) and d (metres to its left).

    world = make_world("grass-edge", seed=3, length_m=2000)
    renderer = Renderer(world)                       # Camera() default: 640x360, 60 deg, 1.4 m
    frame = renderer.render(world.pose(s=100, offset=0.3, yaw=0.02), s_car=100, t=0.0)
    frame.image, frame.labels                        # uint8 (H, W, 3) RGB, uint8 (H, W) Label ids
    sim = Simulation(world); step = sim.step(curvature=0.01)   # closed loop
"""

from pilotnet.sim.camera import Camera
from pilotnet.sim.driver import Driver, DriverParams
from pilotnet.sim.labels import CLASS_NAMES, Label
from pilotnet.sim.render import Renderer, RenderResult
from pilotnet.sim.scenarios import SCENARIOS, make_world
from pilotnet.sim.world import Pose, World

__all__ = [
    "CLASS_NAMES",
    "SCENARIOS",
    "Camera",
    "Driver",
    "DriverParams",
    "Label",
    "Pose",
    "RenderResult",
    "Renderer",
    "World",
    "make_world",
]
