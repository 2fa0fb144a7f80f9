"""The MuJoCo twin of Push-T: a planar T (two boxes) on slide-x/slide-y/hinge-z, a sphere agent, four walls.

Units are the pymunk env's pixels and seconds. The agent is a heavy slide-x/slide-y body whose state the
env overwrites every substep (so it is kinematic, like pymunk's), and only the contact pairs that pymunk
resolves exist: agent–block and block–walls, all frictionless (condim 1).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from s2l_jax.envs import pusht_geometry as geom

# Half-height of every box along z; the sphere agent's centre sits at z = 0, so each contact normal is
# in the plane and a sphere against a box reproduces a circle against a rectangle.
_HALF_Z = 20.0
WALL_LO, WALL_HI, WALL_RADIUS = 5.0, 506.0, 2.0


@dataclasses.dataclass(frozen=True)
class PhysicsParams:
    """The knobs that decide how close MuJoCo's soft contacts come to pymunk's impulses."""

    timestep: float = 0.01  # seconds per physics step (pymunk: 0.01)
    # Tuned on the one-step (teacher-forced) block error against pymunk over expert replays, see
    # benchmarks/mjx_fidelity.py: time constant 2·timestep (MuJoCo's floor) and a high damping ratio.
    solref: tuple[float, float] = (0.02, 5.0)  # contact time constant and damping ratio
    solimp: tuple[float, float, float] = (0.99, 0.99, 0.001)
    # One Newton iteration: teacher-forced, bit-identical to 10 on the expert's pushes (5 of 6400 steps
    # differ under random 40 px target jumps); closed loop, an MLP teacher's per-seed MJX scores equal
    # 10 iterations' on 91 of 100 test seeds (0.432 vs 0.428); 2.5x the env steps/s at B=4096 on an
    # H200 (results/mjx_cpu/NOTE.md). iterations=10 restores the earlier model.
    iterations: int = 1
    ls_iterations: int = 4
    agent_mass: float = 1e4  # >> block mass 1: the block cannot push the agent back within a substep
    margin: float = 0.0  # contact detection margin in pixels
    # pymunk integrates positions with the previous substep's velocities before it detects contacts and
    # solves; True replays that order (the block coasts one substep on its last solved velocity), False
    # uses MuJoCo's semi-implicit Euler (solve, then move with the new velocity).
    pymunk_order: bool = True
    refsafe: bool = True  # MuJoCo's floor on the contact time constant (2 timesteps); False lifts it
    # Contacts the solver sees per substep (MJX's `max_contact_points`: the deepest ones are kept);
    # 0 = all 34 candidates (2 agent–block, 4 per block box and wall). Pushing rarely has more than a
    # handful touching at once, and the solver's cost grows with the rows it carries.
    max_contacts: int = 0

    @property
    def substeps(self) -> int:
        """Physics steps per 0.1 s control step."""
        n = round(0.1 / self.timestep)
        if abs(n * self.timestep - 0.1) > 1e-9:
            raise ValueError(f"timestep {self.timestep} does not divide the 0.1 s control step")
        return n


# Named override sets, usable as items of `parse_physics` ("fast" or "fast,iterations=2").
# fast: 5 substeps of 0.02 s instead of 10 of 0.01 s, and the solver keeps the 8 deepest contacts.
# Closed loop, the main job's U-Net teacher on the 100 test seeds: gap to pymunk +0.021 (the default twin:
# +0.017), per-seed correlation 0.86 (0.87); teacher-forced keypoint error 0.078 px per contact step
# (0.017 px); 3.0x the default's env steps/s at B=1024 on the 2-core CPU (results/mjx_cpu/NOTE.md).
PHYSICS_PRESETS = {"fast": "timestep=0.02,max_contacts=8"}


def parse_physics(overrides: str) -> PhysicsParams:
    """PhysicsParams from "key=value,..." (e.g. "timestep=0.02,iterations=4"); "" or "default" = defaults.

    Tuple fields take "/"-separated values ("solref=0.04/5"). An item may name a preset of
    PHYSICS_PRESETS ("fast"); later items override earlier ones.
    """
    base = PhysicsParams()
    fields = {f.name for f in dataclasses.fields(base)}
    kwargs = {}
    items = overrides.split(",") if overrides not in ("", "default") else []
    items = [sub for item in items for sub in PHYSICS_PRESETS.get(item, item).split(",")]
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(
                f"bad physics override {item!r}: expected key=value with key in {sorted(fields)}"
                f" or a preset in {sorted(PHYSICS_PRESETS)}"
            )
        old = getattr(base, key)
        if isinstance(old, tuple):
            kwargs[key] = tuple(float(v) for v in value.split("/"))
        elif isinstance(old, bool):
            kwargs[key] = value.lower() in ("1", "true", "yes")
        else:
            kwargs[key] = type(old)(value)
    return dataclasses.replace(base, **kwargs)


def _box(name: str, centre: np.ndarray, half: np.ndarray) -> str:
    c = " ".join(f"{v:g}" for v in (*centre, 0.0))
    h = " ".join(f"{v:g}" for v in (*half, _HALF_Z))
    return f'<geom name="{name}" type="box" pos="{c}" size="{h}" contype="0" conaffinity="0"/>'


def _rect_box(name: str, vertices: np.ndarray) -> str:
    lo, hi = vertices.min(0), vertices.max(0)
    return _box(name, (lo + hi) / 2, (hi - lo) / 2)


def _walls() -> list[str]:
    # pymunk's walls are segments of radius 2 along the sides of [5, 506]²; the block only ever meets
    # their inner faces, so each wall is a half-space (a plane; plane–box contacts are cheap in MJX).
    lo, hi = WALL_LO + WALL_RADIUS, WALL_HI - WALL_RADIUS
    planes = {
        "wall_left": ((lo, 0.0), (1, 0)),
        "wall_right": ((hi, 0.0), (-1, 0)),
        "wall_bottom": ((0.0, lo), (0, 1)),
        "wall_top": ((0.0, hi), (0, -1)),
    }
    return [
        f'<geom name="{n}" type="plane" pos="{p[0]:g} {p[1]:g} 0" zaxis="{z[0]} {z[1]} 0" size="0 0 1" '
        'contype="0" conaffinity="0"/>'
        for n, (p, z) in planes.items()
    ]


def pusht_xml(p: PhysicsParams) -> str:
    """The MJCF text of the twin for physics parameters `p`."""
    ref = f"{p.solref[0]:g} {p.solref[1]:g}"
    imp = " ".join(f"{v:g}" for v in p.solimp)
    block_geoms = [_rect_box("bar", geom.BAR_VERTICES), _rect_box("stem", geom.STEM_VERTICES)]
    cog = geom.T_CENTER_OF_GRAVITY
    pairs = [("agent", g) for g in ("bar", "stem")]
    pairs += [(g, w) for g in ("bar", "stem") for w in ("wall_left", "wall_right", "wall_bottom", "wall_top")]
    pair_xml = "\n".join(
        f'<pair geom1="{a}" geom2="{b}" condim="1" solref="{ref}" solimp="{imp}" margin="{p.margin:g}"/>'
        for a, b in pairs
    )
    custom = (
        f'<custom><numeric name="max_contact_points" data="{p.max_contacts}"/></custom>'
        if p.max_contacts > 0
        else ""
    )
    return f"""
<mujoco model="pusht">
  {custom}
  <option timestep="{p.timestep:g}" gravity="0 0 0" integrator="Euler" solver="Newton"
          iterations="{p.iterations}" ls_iterations="{p.ls_iterations}">
    <flag frictionloss="disable" limit="disable" equality="disable" refsafe="{"enable" if p.refsafe else "disable"}"/>
  </option>
  <worldbody>
    {" ".join(_walls())}
    <body name="agent" pos="0 0 0">
      <joint name="agent_x" type="slide" axis="1 0 0"/>
      <joint name="agent_y" type="slide" axis="0 1 0"/>
      <geom name="agent" type="sphere" size="{geom.AGENT_RADIUS:g}" mass="{p.agent_mass:g}"
            contype="0" conaffinity="0"/>
    </body>
    <body name="block" pos="0 0 0">
      <joint name="block_x" type="slide" axis="1 0 0"/>
      <joint name="block_y" type="slide" axis="0 1 0"/>
      <joint name="block_theta" type="hinge" axis="0 0 1"/>
      <inertial pos="{cog[0]:g} {cog[1]:g} 0" mass="1" diaginertia="3000 3000 3000"/>
      {" ".join(block_geoms)}
    </body>
  </worldbody>
  <contact>
    {pair_xml}
  </contact>
</mujoco>
"""


def make_mj_model(p: PhysicsParams | None = None) -> mujoco.MjModel:
    """The compiled MuJoCo model; qpos = [agent_x, agent_y, block_x, block_y, block_theta]."""
    return mujoco.MjModel.from_xml_string(pusht_xml(p or PhysicsParams()))
