"""`SCTConfig`: the single source of truth for the SCT controller's defaults, help text and ranges.

The command line (`vla-sct eval --sct.tau 0.93`), the app's sliders (`TUNABLES`) and the recorded
episode metadata (`config_to_dict`) are all built from this one dataclass, so a default changes in
exactly one place. Field docstrings are the help text tyro shows.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

from sct_core.perturbation import PerturbationConfig
from sct_core.sct_modules.registry import KINDS, GateName, PerturberName, TerminatorName, module_entry
from sct_core.trajectory import TrajectoryConfig
from sct_core.validation import check_positive_int, check_unit_interval


def _default_perturbation() -> PerturbationConfig:
    # gamma is tied to the feature scale: the default features (sct_core.features) are unit-norm,
    # so squared distances lie in [0, 4] and near neighbours sit around 0.01-0.1.
    return PerturbationConfig(gamma=40.0)


@dataclass(frozen=True)
class SCTConfig:
    """Everything the SCT layer around a policy can be told (paper Sec. 2)."""

    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    """Trajectory Evaluation coefficients (paper Eq. 1-3)."""
    perturbation: PerturbationConfig = field(default_factory=_default_perturbation)
    """Grasp Perturbation coefficients (paper Eq. 4-7)."""
    module_ab: bool = True
    """Module A+B: evaluate the early path and perturb grasp actions when it is poor."""
    module_c: bool = True
    """Module C: stop when the camera view matches a remembered success image."""
    gate: GateName = "quality"
    """Module A's gate, by name (sct_core/sct_modules/registry.py): quality opens the perturbation
    window when trajectory quality < quality_threshold."""
    perturber: PerturberName = "lwme"
    """Module B, by name: lwme perturbs around the remembered successful actions (Eq. 4-7)."""
    terminator: TerminatorName = "visual"
    """Module C, by name: visual stops when the best success-image similarity S_max > tau."""
    quality_threshold: float = 0.75
    """The gate opens when trajectory quality falls below this (paper default 0.75)."""
    window: int = 24
    """Evaluation window in control steps (the executed path's last `window` poses)."""
    reevaluate: Literal["once", "sliding"] = "once"
    """'once': evaluate when the window first fills; 'sliding': re-evaluate every step after."""
    perturb_scope: Literal["grasp", "all"] = "grasp"
    """'grasp': perturb from gate opening until the gripper has closed and held; 'all': every step."""
    grasp_hold_steps: int = 5
    """Consecutive close-commanded steps after which the grasp phase counts as done."""
    perturb_gripper: bool = False
    """Also perturb the gripper command (off: the policy's open/close decision is kept)."""
    tau: float = 0.98
    """Termination threshold: stop when the best success-image similarity S_max exceeds it."""
    min_steps_before_stop: int = 20
    """No stop before this many control steps (S_max is scored from step 0)."""
    stop_persistence: int = 1
    """Stop only when S_max > tau held for this many consecutive steps (1: the paper's rule;
    docs/tuning.md measures 5 on the embedded benchmark)."""
    termination_camera: str = "agentview"
    """Camera whose image is compared against the success memories."""
    termination_size: int | None = 64
    """Side length images are resized to before the Pearson match (None: full resolution)."""
    termination_grayscale: bool = True
    """Match grayscale images (faster, and the paper's Pearson score is per pixel anyway)."""
    feature_camera: str = "agentview"
    """Camera behind the default visual feature v (used when a policy has no `features`)."""
    feature_size: int = 16
    """Side length of the downsampled image that forms the default feature vector."""
    feature_grayscale: bool = True
    """Default features from a grayscale image (F = size^2) instead of colour (F = 3 size^2)."""
    memory_scope: Literal["until-success", "grasp"] = "until-success"
    """Which steps of a successful episode enter the memory: all up to the first goal-holding step,
    or only the steps in which the gripper was closing/closed before success."""
    memory_actions: Literal["real", "shuffled"] = "real"
    """Control (sct_core.control_conditions): 'shuffled' gives LWME the memory's actions permuted across its
    entries, features kept, so what survives it does not come from the memory's content."""
    random_stop_rate: float = 0.0
    """Control: stop an episode with this probability at one of `random_stop_steps` (0: off);
    `eval --controls random-stop` sets it to module C's measured stop rate."""
    random_stop_steps: tuple[int, ...] = ()
    """Control: the stop steps the random-stop control draws from (module C's own)."""

    def __post_init__(self) -> None:
        if not isinstance(self.trajectory, TrajectoryConfig):
            raise ValueError(f"trajectory must be a TrajectoryConfig, got {type(self.trajectory).__name__}")
        if not isinstance(self.perturbation, PerturbationConfig):
            raise ValueError(
                f"perturbation must be a PerturbationConfig, got {type(self.perturbation).__name__}"
            )
        for name in (
            "module_ab",
            "module_c",
            "perturb_gripper",
            "termination_grayscale",
            "feature_grayscale",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for kind in KINDS:  # against the registries as they are now (a test may add a variant)
            module_entry(kind, getattr(self, kind))
        check_unit_interval("quality_threshold", self.quality_threshold)
        check_unit_interval("tau", self.tau)
        if check_positive_int("window", self.window) < 4:
            raise ValueError(f"window must be >= 4 control steps (jerk needs 4 poses), got {self.window}")
        check_positive_int("grasp_hold_steps", self.grasp_hold_steps)
        if isinstance(self.min_steps_before_stop, bool) or not isinstance(self.min_steps_before_stop, int):
            raise ValueError(f"min_steps_before_stop must be an int, got {self.min_steps_before_stop!r}")
        if self.min_steps_before_stop < 0:
            raise ValueError(f"min_steps_before_stop must be >= 0, got {self.min_steps_before_stop}")
        if isinstance(self.stop_persistence, bool) or not isinstance(self.stop_persistence, int):
            raise ValueError(f"stop_persistence must be an int, got {self.stop_persistence!r}")
        if self.stop_persistence < 1:
            raise ValueError(f"stop_persistence must be >= 1, got {self.stop_persistence}")
        _check_choice("reevaluate", self.reevaluate, ("once", "sliding"))
        _check_choice("perturb_scope", self.perturb_scope, ("grasp", "all"))
        _check_choice("memory_scope", self.memory_scope, ("until-success", "grasp"))
        _check_choice("memory_actions", self.memory_actions, ("real", "shuffled"))
        check_unit_interval("random_stop_rate", self.random_stop_rate)
        if any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.random_stop_steps):
            raise ValueError(f"random_stop_steps must be step numbers >= 0, got {self.random_stop_steps!r}")
        if self.random_stop_rate > 0 and not self.random_stop_steps:
            raise ValueError("random_stop_rate > 0 needs random_stop_steps to draw the stop step from")
        if self.termination_size is not None:
            check_positive_int("termination_size", self.termination_size)
        check_positive_int("feature_size", self.feature_size)
        for name in ("termination_camera", "feature_camera"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"{name} must be a camera name, got {getattr(self, name)!r}")


def _check_choice(name: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def _coerce(path: str, current: Any, value: Any) -> Any:
    """Convert a slider/CLI value to the type of the field it replaces, or say why not."""
    if value is None:
        return None  # only optional fields accept it; the dataclass check says so otherwise
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ValueError(f"{path} expects a bool, got {value!r}")
    if isinstance(current, int) or current is None:  # None: the optional integer sizes
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{path} expects an integer, got {value!r}") from None
        if not as_float.is_integer():
            raise ValueError(f"{path} expects an integer, got {value!r}")
        return int(as_float)
    if isinstance(current, float):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{path} expects a number, got {value!r}") from None
    return value


def replace_path(cfg: Any, path: str, value: Any, _prefix: str = "") -> Any:
    """Return `cfg` with the (dotted) field `path` set to `value`, validated by the dataclasses.

    `replace_path(cfg, "perturbation.alpha", 0.3)`; an unknown field raises a ValueError listing
    the fields that exist at that level.
    """
    head, _, rest = path.partition(".")
    names = [f.name for f in dataclasses.fields(cfg)]
    if head not in names:
        raise ValueError(
            f"unknown config field {_prefix + path!r}: {type(cfg).__name__} has {', '.join(names)}"
        )
    current = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"config field {_prefix + head!r} has no sub-field {rest!r}")
        return dataclasses.replace(cfg, **{head: replace_path(current, rest, value, f"{_prefix}{head}.")})
    if dataclasses.is_dataclass(current):
        raise ValueError(f"config field {_prefix + path!r} is a group; name one of its fields")
    return dataclasses.replace(cfg, **{head: _coerce(_prefix + path, current, value)})


def get_path(cfg: Any, path: str) -> Any:
    """The value of a dotted field (`get_path(cfg, "perturbation.alpha")`)."""
    for part in path.split("."):
        if not dataclasses.is_dataclass(cfg) or part not in {f.name for f in dataclasses.fields(cfg)}:
            raise ValueError(f"unknown config field {path!r}")
        cfg = getattr(cfg, part)
    return cfg


@dataclass(frozen=True)
class AblationRow:
    """One ablation row: the module switches, optionally module choices or parameters (dotted
    `SCTConfig` paths, applied by `with_modules` on top of the run's settings) and the label the
    tables print. The four rows of paper Table 2 are `ablation` rows: `--modules ablation`."""

    ab: bool  # module A+B on
    c: bool  # module C on
    label: str = ""  # the tables' name for it (default: the row's name)
    overrides: Mapping[str, Any] = field(default_factory=dict)  # e.g. {"gate": "...", "tau": 0.9}
    ablation: bool = False  # one of the rows `--modules ablation` runs
    reference: str = ""  # a control row's: the row it is compared with besides the baseline

    def __post_init__(self) -> None:
        switches = {"module_ab", "module_c"} & set(self.overrides)
        if switches:
            raise ValueError(
                f"AblationRow: set the switches with ab= and c=, not overrides {sorted(switches)}"
            )
        object.__setattr__(self, "overrides", MappingProxyType(dict(self.overrides)))


# Every `--modules` choice (besides "ablation"): name -> row. A variant row is one line here.
ROWS: dict[str, AblationRow] = {
    "none": AblationRow(False, False, "baseline", ablation=True),
    "ab": AblationRow(True, False, "A+B", ablation=True),
    "c": AblationRow(False, True, "C", ablation=True),
    "all": AblationRow(True, True, "VLA-SCT (A+B+C)", ablation=True),
    # issue #25's variants (module C off: it stops almost nothing at the tuned tau) and their controls
    "grasp": AblationRow(True, False, "grasp-time B", {"gate": "approach"}),
    "knn": AblationRow(True, False, "local-memory B", {"perturber": "knn"}),
    "grasp-knn": AblationRow(True, False, "grasp-time local B", {"gate": "approach", "perturber": "knn"}),
    "learned": AblationRow(True, False, "learned gate, B", {"gate": "learned"}),
    "learned-knn": AblationRow(True, False, "learned gate, local B", {"gate": "learned", "perturber": "knn"}),
    "grasp-random": AblationRow(
        True, False, "grasp-time B, random timing", {"gate": "random-window"}, reference="grasp"
    ),
    "knn-shuffled": AblationRow(
        True, False, "local-memory B, shuffled memory", {"perturber": "knn", "memory_actions": "shuffled"},
        reference="knn",
    ),
    "grasp-knn-random": AblationRow(
        True, False, "grasp-time local B, random timing", {"gate": "random-window", "perturber": "knn"},
        reference="grasp-knn",
    ),
    "grasp-knn-shuffled": AblationRow(
        True, False, "grasp-time local B, shuffled memory",
        {"gate": "approach", "perturber": "knn", "memory_actions": "shuffled"}, reference="grasp-knn",
    ),
}  # fmt: skip
ROW_NAMES = tuple(ROWS)
# `--modules GROUP` runs these rows in one eval (the same episodes, so they pair): name -> rows;
# "ablation" (the rows marked `ablation`, read when asked) is a group too.
ROW_GROUPS: dict[str, tuple[str, ...]] = {
    "grasp-time": ("none", "grasp-knn", "grasp-knn-random", "grasp-knn-shuffled"),
    "learned-gate": ("none", "learned"),
    "grasp-knn-pair": ("none", "grasp-knn"),  # the variant alone against the baseline (more pairs per hour)
    # each mechanism alone with its control, the learned gate alone and with the local B
    "variants": ("none", "grasp", "grasp-random", "knn", "knn-shuffled", "learned", "learned-knn"),
}
GROUP_NAMES = ("ablation", *ROW_GROUPS)


def row_entry(name: str) -> AblationRow:
    if name not in ROWS:
        raise ValueError(f"modules must be one of {', '.join(ROWS)}; got {name!r}")
    return ROWS[name]


def ablation_rows(group: str = "ablation") -> tuple[str, ...]:
    """The rows `--modules GROUP` runs (default: ablation, the rows marked so, in registry order)."""
    if group == "ablation":
        return tuple(name for name, row in ROWS.items() if row.ablation)
    return ROW_GROUPS[group]


def references() -> dict[str, str]:
    """Control row -> the row it is compared with (`AblationRow.reference`)."""
    return {name: row.reference for name, row in ROWS.items() if row.reference}


def row_label(name: str) -> str:
    """The tables' name of row `name` (a name that is no row is its own label)."""
    row = ROWS.get(name)
    return (row.label or name) if row is not None else name


def with_modules(cfg: SCTConfig, modules: str) -> SCTConfig:
    """The same config with the module switches (and overrides) of one row of `ROWS`."""
    row = row_entry(modules)
    cfg = dataclasses.replace(cfg, module_ab=row.ab, module_c=row.c)
    for path, value in row.overrides.items():
        cfg = replace_path(cfg, path, value)
    return cfg


def modules_name(cfg: SCTConfig) -> str:
    """Inverse of `with_modules`: the row a config belongs to, the most specific one (most
    overrides) among those whose switches and overrides it matches, the first of equals."""
    fits = [
        (len(row.overrides), -i, name)
        for i, (name, row) in enumerate(ROWS.items())
        if (row.ab, row.c) == (cfg.module_ab, cfg.module_c)
        and all(get_path(cfg, path) == value for path, value in row.overrides.items())
    ]
    if not fits:
        raise ValueError(f"no --modules row has module_ab={cfg.module_ab}, module_c={cfg.module_c}")
    return max(fits)[2]


def config_to_dict(cfg: Any) -> dict:
    """Plain JSON-able values (tuples become lists)."""
    out: dict = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = config_to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out


def config_from_dict(data: dict, cls: type = SCTConfig) -> Any:
    """Inverse of `config_to_dict`; unknown keys are an error, missing keys take the defaults."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} must be read from a dict, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {', '.join(unknown)}; known: {', '.join(fields)}")
    kwargs = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            kwargs[name] = config_from_dict(value, hint)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


@dataclass(frozen=True)
class Tunable:
    """One knob the app shows as a slider: dotted config path, label, range, step and help."""

    path: str
    label: str
    low: float
    high: float
    step: float
    help: str

    def __post_init__(self) -> None:
        if not self.low < self.high or self.step <= 0:
            raise ValueError(f"Tunable {self.path}: need low < high and step > 0")


def _tunables(*items: Tunable) -> dict[str, Tunable]:
    return {item.path.split(".")[-1]: item for item in items}


TUNABLES: dict[str, Tunable] = _tunables(
    Tunable("quality_threshold", "quality threshold", 0.0, 1.0, 0.01, "gate opens when quality < this"),
    Tunable("window", "window (steps)", 4, 96, 1, "evaluation window in control steps"),
    Tunable("tau", "termination tau", 0.5, 1.0, 0.001, "stop when best success similarity > tau"),
    Tunable("min_steps_before_stop", "min steps before stop", 0, 200, 1, "no stop before this step"),
    Tunable("stop_persistence", "stop persistence (steps)", 1, 20, 1, "S_max > tau for this many steps"),
    Tunable("perturbation.alpha", "alpha (pull to mean)", 0.0, 1.0, 0.01, "Eq. 7 gravity term weight"),
    Tunable("perturbation.beta", "beta (anisotropic)", 0.0, 2.0, 0.01, "Eq. 7 scale of N(0, beta Q_reg)"),
    Tunable("perturbation.temperature", "temperature T", 0.0, 2.0, 0.01, "Eq. 7 sampling temperature"),
    Tunable("perturbation.sigma", "sigma (isotropic)", 0.0, 0.5, 0.005, "Eq. 7 isotropic noise std"),
    Tunable("perturbation.gamma", "gamma (RBF)", 0.1, 200.0, 0.1, "Eq. 4 RBF decay rate"),
)


def _check_tables() -> None:
    # A typo in the tables must fail at import, not when a user drags a slider or runs a row.
    cfg = SCTConfig()
    for t in TUNABLES.values():
        get_path(cfg, t.path)
    for name in ROWS:
        with_modules(cfg, name)
    for group, names in ROW_GROUPS.items():
        unknown = [n for n in names if n not in ROWS]
        if unknown or group in ROWS:
            raise ValueError(f"ROW_GROUPS[{group!r}]: no such row {unknown} or the name of a row")
    for name, ref in references().items():
        if ref not in ROWS:
            raise ValueError(f"ROWS[{name!r}].reference {ref!r} is no row")


_check_tables()
