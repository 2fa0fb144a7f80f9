"""The MuJoCo twin of Push-T: a planar T (two boxes) on slide-x/slide-y/hinge-z, a sphere agent, four walls.

Units are the pymunk env's pixels and seconds. The agent is a heavy slide-x/slide-y body whose state the
env overwrites every substep (so it is kinematic, like pymunk's), and only the contact pairs that pymunk
resolves exist: agent–block and block–walls, all frictionless (condim 1). The walls are pymunk's thin
segments (radius 2), which the kinematic agent can push the block partly across: see `WallPlanes`.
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
    # H200 (results/mjx_cpu/NOTE.md). iterations=10 restores the earlier model. (Measured with the
    # earlier walls="planes", eulerdamp=True; see `eulerdamp` for what one iteration did there.)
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
    # 0 = all 34 candidates (2 agent–block; 32 block–wall: one per box corner and wall, or 4 per box and
    # wall with walls="planes"/"boxes"). Pushing rarely has more than a handful touching at once, and the
    # solver's cost grows with the rows it carries. 16: at most 9 were touching in any substep of random
    # pushes into the walls and corners (benchmarks/record_wall_trajectories.py); the one-step errors
    # there are those of all 34 (expert replays: identical), and it pays for the walls' corner contacts.
    max_contacts: int = 16
    # How the walls are modelled: "segments" (pymunk's thin segments: a box of the block pushed partly
    # across a wall is pushed out on the side it lies mostly on, see WallPlanes), "planes" (the earlier
    # half-spaces bounded by the inner faces, which push such a box back inside however far it went;
    # with eulerdamp=True and max_contacts=0 the earlier model, preset "earlier"), "boxes" (the
    # segments as thin boxes through MJX's box–box contacts: a reference for "segments", 2-3x slower).
    walls: str = "segments"
    # MuJoCo's Euler integrator recomputes the acceleration from the constraint forces (to integrate
    # joint damping implicitly; the twin has none). After one solver iteration that is not converged the
    # two disagree, and the forces can be far off: the bar 1 px into a wall and the stem 91 px behind it
    # gave an acceleration of 4.5e3 px/s² (converged: 9.1e3) with contact forces of 2.7e6, which sent
    # the block 270 px into the arena in one step (the earlier walls' "ejection"). False integrates the
    # solver's acceleration, which is the force-based one once the solve has converged.
    eulerdamp: bool = False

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
# (0.017 px); 3.0x the default's env steps/s at B=1024 on the 2-core CPU (results/mjx_cpu/NOTE.md);
# measured with the earlier walls="planes", eulerdamp=True.
# earlier: the default model before the walls became pymunk's segments (half-space walls, Euler's
# implicit-damping pass, all 34 contacts), for comparisons.
PHYSICS_PRESETS = {
    "fast": "timestep=0.02,max_contacts=8",
    "earlier": "walls=planes,eulerdamp=1,max_contacts=0",
}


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


BLOCK_BOXES = ("bar", "stem")
# pymunk's walls (`pusht.make_space`): static segments of radius 2 along the sides of [5, 506]², each as
# its inward unit normal and a point of its centre line.
WALLS = {
    "wall_left": ((1.0, 0.0), (WALL_LO, WALL_LO)),
    "wall_right": ((-1.0, 0.0), (WALL_HI, WALL_LO)),
    "wall_bottom": ((0.0, 1.0), (WALL_LO, WALL_LO)),
    "wall_top": ((0.0, -1.0), (WALL_LO, WALL_HI)),
}


@dataclasses.dataclass(frozen=True)
class WallPlanes:
    """The `walls="segments"` model's planes, one per (block box, wall) pair, geoms 0..7 in this order.

    A box meets a thin wall from one side or the other: with s = the signed distance inside the wall's
    inner face along its inward normal and [lo, hi] the box's extent in s, the box leaves the wall inwards
    by -lo or outwards by hi + 2·radius, and pymunk's segment–polygon contact takes the shorter way (the
    other separating axes are far longer for a wall that spans the box). Its plane then lies on the inner
    face facing in, or on the outer face facing out; a box clear of the wall touches neither.
    """

    box: np.ndarray  # (8,) index into BLOCK_BOXES
    normal: np.ndarray  # (8, 2) the wall's inward normal
    offset: np.ndarray  # (8,) normal · (a point of the inner face)
    pos_in: np.ndarray  # (8, 3) plane on the inner face, facing in
    quat_in: np.ndarray  # (8, 4)
    pos_out: np.ndarray  # (8, 3) plane on the outer face, facing out
    quat_out: np.ndarray  # (8, 4)


def _z_to(normal: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.array([normal[0], normal[1], 0.0]))
    return quat


def wall_planes() -> WallPlanes:
    """The (box, wall) planes' table (see WallPlanes)."""
    rows = [(b, np.asarray(n), np.asarray(c)) for b in range(len(BLOCK_BOXES)) for n, c in WALLS.values()]
    # a plane's point along itself is immaterial: keep the normal's component only
    pos = lambda n, c, side: np.array([*(n * (n @ c + side * WALL_RADIUS)), 0.0]) + 0.0  # no -0
    return WallPlanes(
        box=np.array([b for b, _, _ in rows]),
        normal=np.stack([n for _, n, _ in rows]),
        offset=np.array([n @ c + WALL_RADIUS for _, n, c in rows]),
        pos_in=np.stack([pos(n, c, 1.0) for _, n, c in rows]),
        quat_in=np.stack([_z_to(n) for _, n, _ in rows]),
        pos_out=np.stack([pos(n, c, -1.0) for _, n, c in rows]),
        quat_out=np.stack([_z_to(-n) for _, n, _ in rows]),
    )


def _plane(name: str, pos: np.ndarray, normal: np.ndarray) -> str:
    return (
        f'<geom name="{name}" type="plane" pos="{pos[0]:g} {pos[1]:g} 0" zaxis="{normal[0]:g} {normal[1]:g} 0" '
        'size="0 0 1" contype="0" conaffinity="0"/>'
    )


# Corner points of the block's boxes for the "segments" walls: spheres this small touch a plane where
# the corner does (1e-3 px early).
_CORNER_RADIUS = 1e-3


def _box_corners() -> np.ndarray:
    """(2, 4, 2) the corners of BLOCK_BOXES, block-local."""
    rect = lambda v: np.array(
        [(x, y) for x in (v[:, 0].min(), v[:, 0].max()) for y in (v[:, 1].min(), v[:, 1].max())]
    )
    return np.stack([rect(geom.BAR_VERTICES), rect(geom.STEM_VERTICES)])


def _segment_walls() -> tuple[list[str], list[str], list[tuple[str, str]]]:
    # One plane per (box, wall), placed every substep by `mjx_pusht.contact_model` (see WallPlanes) and
    # written here on the inner faces, against each of that box's corners. A polygon meets a straight
    # face at its vertices, so each corner past the plane is a contact of its own depth, like pymunk's
    # segment–polygon contact points (MJX's plane–box contact keeps the deepest corner only, so a box
    # pressed into a wall at a slight tilt pivots on one corner). Plane–sphere pairs are cheap in MJX:
    # the 32 cost about what the 8 plane–box pairs did, where box–box pairs cost ~10x as much.
    t = wall_planes()
    names = [f"{w}_{b}" for b in BLOCK_BOXES for w in WALLS]
    walls = [_plane(n, p, z) for n, p, z in zip(names, t.pos_in, t.normal)]
    corners, pairs = [], []
    for b, (box, pts) in enumerate(zip(BLOCK_BOXES, _box_corners())):
        for k, (x, y) in enumerate(pts):
            corners.append(
                f'<geom name="{box}_corner{k}" type="sphere" pos="{x:g} {y:g} 0" size="{_CORNER_RADIUS:g}" '
                'contype="0" conaffinity="0"/>'
            )
            pairs += [(f"{box}_corner{k}", n) for n, tb in zip(names, t.box) if tb == b]
    return walls, corners, pairs


def _plane_walls() -> tuple[list[str], list[str], list[tuple[str, str]]]:
    # The earlier model: each wall a half-space bounded by the segment's inner face. Right while the block
    # only meets inner faces; a block pushed partly across a wall is thrown back inside.
    t = wall_planes()
    walls = [_plane(w, p, z) for w, p, z in zip(WALLS, t.pos_in, t.normal)]
    return walls, [], [(b, w) for b in BLOCK_BOXES for w in WALLS]


# Half-height of the thin wall boxes: box–box contacts take the axis of least overlap, and z must never
# be it (the block's boxes span 124 px at most in the plane; the z overlap is _HALF_Z + this).
_WALL_HALF_Z = 10 * _HALF_Z


def _box_walls() -> tuple[list[str], list[str], list[tuple[str, str]]]:
    # Each segment as a box of half-thickness 2 along it, lengthened by the radius at both ends: MJX's
    # box–box test takes the least-overlap axis of all separating axes and clips the faces, a reference
    # for "segments" (which keeps the wall's normal axis only) at 2-3x its cost per step.
    walls = []
    for name, (n, c) in WALLS.items():
        n, c = np.asarray(n), np.asarray(c)
        along = np.abs(np.array([-n[1], n[0]]))
        centre = c + along * (WALL_HI - WALL_LO) / 2
        half = along * ((WALL_HI - WALL_LO) / 2 + WALL_RADIUS) + np.abs(n) * WALL_RADIUS
        h = " ".join(f"{v:g}" for v in (*half, _WALL_HALF_Z))
        walls.append(
            f'<geom name="{name}" type="box" pos="{centre[0]:g} {centre[1]:g} 0" size="{h}" '
            'contype="0" conaffinity="0"/>'
        )
    return walls, [], [(b, w) for b in BLOCK_BOXES for w in WALLS]


_WALL_MODELS = {"segments": _segment_walls, "planes": _plane_walls, "boxes": _box_walls}


def _walls(kind: str) -> tuple[list[str], list[str], list[tuple[str, str]]]:
    """The wall geoms (the model's first), extra block geoms, and the (block geom, wall geom) pairs."""
    if kind not in _WALL_MODELS:
        raise ValueError(f"unknown wall model {kind!r}: expected one of {sorted(_WALL_MODELS)}")
    return _WALL_MODELS[kind]()


def pusht_xml(p: PhysicsParams) -> str:
    """The MJCF text of the twin for physics parameters `p`."""
    ref = f"{p.solref[0]:g} {p.solref[1]:g}"
    imp = " ".join(f"{v:g}" for v in p.solimp)
    block_geoms = [_rect_box("bar", geom.BAR_VERTICES), _rect_box("stem", geom.STEM_VERTICES)]
    cog = geom.T_CENTER_OF_GRAVITY
    wall_geoms, corner_geoms, wall_pairs = _walls(p.walls)
    pairs = [("agent", g) for g in BLOCK_BOXES] + wall_pairs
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
    <flag frictionloss="disable" limit="disable" equality="disable" refsafe="{"enable" if p.refsafe else "disable"}"{"" if p.eulerdamp else ' eulerdamp="disable"'}/>
  </option>
  <worldbody>
    {" ".join(wall_geoms)}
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
      {" ".join(block_geoms + corner_geoms)}
    </body>
  </worldbody>
  <contact>
    {pair_xml}
  </contact>
</mujoco>
"""


def make_mj_model(p: PhysicsParams | None = None) -> mujoco.MjModel:
    """The compiled MuJoCo model; qpos = [agent_x, agent_y, block_x, block_y, block_theta]."""
    p = p or PhysicsParams()
    model = mujoco.MjModel.from_xml_string(pusht_xml(p))
    if p.walls == "segments":  # `mjx_pusht.contact_model` places geoms 0..7
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(8)]
        assert names == [f"{w}_{b}" for b in BLOCK_BOXES for w in WALLS], names
    return model
