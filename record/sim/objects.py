"""The object catalogue: grasped objects (seen and unseen sets), environment objects, gripper.

Sizes in metres, object frames arbitrary (the grasp is sampled per episode). The unseen set is
made of different geometry, not rescaled seen objects: prisms with other cross-sections, a
frustum, a staple, a spike with a pyramid point and a knob with a spherical end, none of which
occur in the seen set.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation

from record.sim.geometry import (
    Body,
    box,
    cylinder,
    prism,
    pyramid,
    regular_polygon,
    sphere,
)
from store.contract import FT_MOUNT

__all__ = ["ENVIRONMENT", "GRASPED", "Gripper", "environment_object", "grasped_object"]

_TRIANGLE = np.array([[0.0, 0.026], [-0.0225, -0.013], [0.0225, -0.013]])
_WEDGE = np.array([[-0.025, -0.0175], [0.025, -0.0175], [-0.025, 0.0175]])

_MOUNT_ROT = Rotation.from_quat(FT_MOUNT.rotation).as_matrix()
_MOUNT_POS = np.array(FT_MOUNT.translation)

# name -> (object set, density kg/m^3, parts builder)
GRASPED = {
    "block": ("seen", 700, lambda: [box((0.04, 0.05, 0.07))]),
    "bar": ("seen", 2700, lambda: [box((0.022, 0.03, 0.13))]),
    "cylinder": ("seen", 1200, lambda: [cylinder(0.018, 0.10)]),
    "tri_prism": ("seen", 900, lambda: [prism(_TRIANGLE, 0.09, axis=1)]),
    "wedge": ("seen", 700, lambda: [prism(_WEDGE, 0.04, axis=1)]),
    "l_bracket": ("seen", 1400, lambda: [box((0.02, 0.04, 0.10), (0, 0, 0.01)),
                                          box((0.06, 0.04, 0.02), (0.02, 0, -0.05))]),
    "t_bar": ("seen", 1400, lambda: [box((0.02, 0.03, 0.10), (0, 0, 0.01)),
                                      box((0.08, 0.03, 0.02), (0, 0, -0.05))]),
    "hammer": ("seen", 1100, lambda: [cylinder(0.012, 0.10, (0, 0, 0.02)),
                                       box((0.07, 0.025, 0.025), (0, 0, -0.0425))]),
    "screwdriver": ("seen", 1100, lambda: [cylinder(0.014, 0.08, (0, 0, 0.02)),
                                            cylinder(0.004, 0.045, (0, 0, -0.0425))]),
    "plate": ("seen", 1200, lambda: [box((0.07, 0.012, 0.09))]),
    "hex_prism": ("unseen", 900, lambda: [prism(regular_polygon(0.022, 6), 0.09)]),
    "frustum": ("unseen", 900, lambda: [cylinder(0.022, 0.09, radius_bottom=0.011)]),
    "staple": ("unseen", 1400, lambda: [box((0.075, 0.03, 0.016), (0, 0, 0.03)),
                                         box((0.016, 0.03, 0.06), (-0.0295, 0, -0.008)),
                                         box((0.016, 0.03, 0.06), (0.0295, 0, -0.008))]),
    "spike": ("unseen", 1100, lambda: [box((0.03, 0.03, 0.06), (0, 0, 0.03)),
                                        pyramid(0.05, 0.045, (0, 0, 0.0))]),
    "knob": ("unseen", 1000, lambda: [cylinder(0.013, 0.08, (0, 0, 0.04)),
                                       sphere(0.024, (0, 0, -0.012))]),
}

# name -> (object set, role, parts builder); role "fixed" objects can be pressed against,
# "movable" ones are the middle link of a chain.
ENVIRONMENT = {
    "env_block": ("seen", "fixed", lambda: [box((0.08, 0.08, 0.05), (0, 0, 0.025))]),
    "env_slab": ("seen", "fixed", lambda: [box((0.15, 0.10, 0.025), (0, 0, 0.0125))]),
    "env_puck": ("seen", "fixed", lambda: [cylinder(0.045, 0.035, (0, 0, 0.0175))]),
    "env_wall": ("seen", "fixed", lambda: [box((0.04, 0.20, 0.08), (0, 0, 0.04))]),
    "env_cube": ("seen", "movable", lambda: [box((0.045, 0.045, 0.045), (0, 0, 0.0225))]),
    "env_hex": ("unseen", "fixed", lambda: [prism(regular_polygon(0.05, 6), 0.04, (0, 0, 0.02))]),
    "env_step": ("unseen", "fixed", lambda: [box((0.12, 0.07, 0.06), (0, 0, 0.03))]),
    "env_rail": ("unseen", "fixed", lambda: [box((0.03, 0.22, 0.05), (0, 0, 0.025))]),
    "env_brick": ("unseen", "movable", lambda: [box((0.06, 0.032, 0.035), (0, 0, 0.0175))]),
}


@functools.cache
def grasped_object(name: str) -> Body:
    """The grasped object ``name`` of :data:`GRASPED`."""
    _, density, parts = GRASPED[name]
    return Body(name, parts(), density)


@functools.cache
def environment_object(name: str) -> Body:
    """The environment object ``name`` of :data:`ENVIRONMENT` (its base at z = 0)."""
    return Body(name, ENVIRONMENT[name][2](), 1000.0)


class Gripper:
    """A parallel gripper with GelSight-Mini-like pads, in the tool frame G.

    G: origin at the TCP (midway between the pad centres), z along the approach (from the wrist
    to the fingertips), y the closing axis (left finger at +y). The force-torque sensor sits on
    the wrist where the recording contract mounts it (``store.contract.FT_MOUNT``).
    """

    pad_size = (0.0186, 0.0143)  # (x, z) extent of the gel, metres
    finger_thickness = 0.008
    mass = 0.55  # kg below the sensor: gripper body and fingers
    com = np.array([0.0, 0.0, -0.085])

    @staticmethod
    def sensor_pose(g_rot: np.ndarray, g_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The F/T sensor's axes (3, 3: sensor to world) and origin (3,) for the tool frame at
        ``g_rot`` (G to world) and ``g_pos``."""
        return g_rot @ _MOUNT_ROT, g_pos + g_rot @ _MOUNT_POS

    @staticmethod
    @functools.lru_cache(maxsize=8)  # rebuilt per frame otherwise: hulls are not free
    def parts(opening: float) -> list:
        """Finger, body, wrist and arm-link parts for a finger gap of ``opening`` metres."""
        t, half = Gripper.finger_thickness, opening / 2
        return [
            box((0.02, t, 0.052), (0, half + t / 2, -0.015)),
            box((0.02, t, 0.052), (0, -half - t / 2, -0.015)),
            box((0.07, opening + 2 * t + 0.03, 0.05), (0, 0, -0.066)),
            cylinder(0.035, 0.07, (0, 0, -0.126)),
            cylinder(0.045, 0.30, (0, 0, -0.31)),
        ]
