"""Objects of the embedded benchmark, each an MJCF body built from primitives.

Every body's origin is the centre of its collision geometry's bounding box, so `{name}_pos` in the
privileged observation is the object's centre. Movable objects carry a free joint; the plate and
the basket are movable too (as in LIBERO), the cabinet and the goal zones are fixed and are moved
between episodes through `model.body_pos`.
"""

from __future__ import annotations

from dataclasses import dataclass

MOVABLE = ("box", "cylinder", "bowl", "plate", "basket")
KINDS = (*MOVABLE, "cabinet", "zone")
DRAWER_TRAVEL = 0.16  # metres the drawer slides out


@dataclass(frozen=True)
class ObjectSpec:
    """`size` is the half extent (x, y, z) of the object's bounding box when yaw is 0."""

    name: str
    kind: str
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    mass: float = 0.1
    label: str = ""  # the words instructions use, e.g. "black bowl"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ObjectSpec.kind must be one of {KINDS}, got {self.kind!r}")
        if len(self.size) != 3 or min(self.size) <= 0:
            raise ValueError(f"ObjectSpec.size must be 3 positive half extents, got {self.size!r}")
        if self.mass <= 0:
            raise ValueError(f"ObjectSpec.mass must be > 0, got {self.mass!r}")

    @property
    def movable(self) -> bool:
        return self.kind in MOVABLE

    @property
    def half_height(self) -> float:
        return self.size[2]

    def contact_xml(self) -> str:
        """Contact exclusions: a drawer slides inside its (fixed) cabinet without touching it."""
        return f'<exclude body1="{self.name}" body2="{self.name}_drawer"/>' if self.kind == "cabinet" else ""

    def xml(self) -> str:
        """The body (at the origin; the env places it) with its geoms and, if movable, a free joint."""
        rgba = " ".join(f"{c:g}" for c in self.rgba)
        body = _BUILDERS[self.kind](self, rgba)
        joint = f'<freejoint name="{self.name}_free"/>' if self.movable else ""
        inertial = f'<inertial pos="0 0 0" mass="{self.mass}" diaginertia="{_inertia(self)}"/>'
        return f'<body name="{self.name}">{joint}{inertial if self.movable else ""}{body}</body>'


def _inertia(o: ObjectSpec) -> str:
    hx, hy, hz = o.size
    m = o.mass / 3.0
    return f"{m * (hy**2 + hz**2):.3g} {m * (hx**2 + hz**2):.3g} {m * (hx**2 + hy**2):.3g}"


def _geom(name: str, kind: str, size: str, pos: str, rgba: str, extra: str = "") -> str:
    return f'<geom name="{name}" type="{kind}" size="{size}" pos="{pos}" rgba="{rgba}" {extra}/>'


_OBJ = 'class="object"'
_VIS = 'contype="0" conaffinity="0" group="1"'


def _box(o: ObjectSpec, rgba: str) -> str:
    hx, hy, hz = o.size
    return _geom(f"{o.name}_g0", "box", f"{hx} {hy} {hz}", "0 0 0", rgba, _OBJ)


def _cylinder(o: ObjectSpec, rgba: str) -> str:
    r, _, hz = o.size
    label = _geom(
        f"{o.name}_label", "cylinder", f"{r + 0.0008} {hz * 0.45}", "0 0 0", "0.95 0.95 0.9 1", _VIS
    )
    return _geom(f"{o.name}_g0", "cylinder", f"{r} {hz}", "0 0 0", rgba, _OBJ) + label


def _bowl(o: ObjectSpec, rgba: str) -> str:
    # A solid puck with a dark inner disk drawn on top: it grasps like a bowl held by its body.
    r, _, hz = o.size
    inner = _geom(f"{o.name}_inside", "cylinder", f"{r * 0.8} 0.001", f"0 0 {hz}", "0.02 0.02 0.02 1", _VIS)
    rim = _geom(
        f"{o.name}_rim", "cylinder", f"{r * 1.0005} 0.003", f"0 0 {hz - 0.003}", "0.3 0.3 0.3 1", _VIS
    )
    return _geom(f"{o.name}_g0", "cylinder", f"{r} {hz}", "0 0 0", rgba, _OBJ) + inner + rim


def _plate(o: ObjectSpec, rgba: str) -> str:
    r, _, hz = o.size
    rim = _geom(f"{o.name}_rim", "cylinder", f"{r * 0.75} 0.0005", f"0 0 {hz}", "0.85 0.85 0.85 1", _VIS)
    return _geom(f"{o.name}_g0", "cylinder", f"{r} {hz}", "0 0 0", rgba, _OBJ) + rim


def _walls(name: str, hx: float, hy: float, hz: float, t: float, rgba: str, z0: float = 0.0) -> str:
    """Four walls of a box-shaped container (half extents hx, hy, hz, wall thickness t)."""
    walls = [
        (f"{hx - t / 2} 0", f"{t / 2} {hy} {hz}"),
        (f"{-hx + t / 2} 0", f"{t / 2} {hy} {hz}"),
        (f"0 {hy - t / 2}", f"{hx} {t / 2} {hz}"),
        (f"0 {-hy + t / 2}", f"{hx} {t / 2} {hz}"),
    ]
    return "".join(
        _geom(f"{name}_w{i}", "box", size, f"{xy} {z0}", rgba, _OBJ) for i, (xy, size) in enumerate(walls)
    )


def _basket(o: ObjectSpec, rgba: str) -> str:
    hx, hy, hz = o.size
    floor = _geom(f"{o.name}_g0", "box", f"{hx} {hy} 0.004", f"0 0 {-hz + 0.004}", rgba, _OBJ)
    return floor + _walls(o.name, hx, hy, hz, 0.008, rgba)


def _zone(o: ObjectSpec, rgba: str) -> str:
    hx, hy, hz = o.size
    return _geom(f"{o.name}_g0", "box", f"{hx} {hy} {hz}", "0 0 0", rgba, _VIS)


def _cabinet(o: ObjectSpec, rgba: str) -> str:
    """A fixed cabinet that opens towards +x, with one drawer on a slide joint and a handle site."""
    hx, hy, hz = o.size
    t = 0.01
    shell = _geom(f"{o.name}_g0", "box", f"{hx} {hy} {t / 2}", f"0 0 {hz - t / 2}", rgba, _OBJ)
    shell += _geom(f"{o.name}_g1", "box", f"{hx} {hy} {t / 2}", f"0 0 {-hz + t / 2}", rgba, _OBJ)
    shell += _geom(f"{o.name}_g2", "box", f"{hx} {t / 2} {hz}", f"0 {hy - t / 2} 0", rgba, _OBJ)
    shell += _geom(f"{o.name}_g3", "box", f"{hx} {t / 2} {hz}", f"0 {-hy + t / 2} 0", rgba, _OBJ)
    shell += _geom(f"{o.name}_g4", "box", f"{t / 2} {hy} {hz}", f"{-hx + t / 2} 0 0", rgba, _OBJ)
    dx, dy, dz = hx - t, hy - t - 0.002, hz - t - 0.004  # drawer half extents inside the shell
    front = "0.55 0.35 0.2 1"
    drawer = _geom(f"{o.name}_d0", "box", f"{dx} {dy} {t / 2}", f"0 0 {-dz + t / 2}", front, _OBJ)
    drawer += _walls(f"{o.name}_d", dx, dy, dz * 0.6, t, front, z0=-dz * 0.4)
    drawer += _geom(f"{o.name}_front", "box", f"{t / 2} {hy} {hz}", f"{hx - t / 2} 0 0", front, _OBJ)
    # The handle sticks out 5 cm so that the hand can pinch its tip (the site) clear of the front.
    drawer += _geom(
        f"{o.name}_handle", "box", "0.025 0.012 0.01", f"{hx + 0.025} 0 0", "0.75 0.75 0.78 1", _OBJ
    )
    drawer += f'<site name="{o.name}_handle" pos="{hx + 0.036} 0 0" size="0.006" group="4"/>'
    slide = (
        f'<joint name="{o.name}_slide" type="slide" axis="1 0 0" range="0 {DRAWER_TRAVEL}" damping="8" '
        'frictionloss="0.5" armature="0.05"/>'
    )
    inertial = '<inertial pos="0 0 0" mass="0.4" diaginertia="0.002 0.002 0.002"/>'
    return f'{shell}<body name="{o.name}_drawer">{slide}{inertial}{drawer}</body>'


_BUILDERS = {
    "box": _box,
    "cylinder": _cylinder,
    "bowl": _bowl,
    "plate": _plate,
    "basket": _basket,
    "zone": _zone,
    "cabinet": _cabinet,
}
