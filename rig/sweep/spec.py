"""What a sweep runs: its targets, its ``--set`` axes, its seeds, and the plan of runs.

An axis is one ``--set KEY=VALUES`` (or one entry of a sweep profile's ``[sweep.set]``). KEY
names a value of a profile by where it sits, with a prefix that says which profile:

* ``control.<field>``: a control parameter (:class:`~rig.control.params.ControlParams`) of the
  law being run (``[gains.<law>]`` of the experiment profile; for the backpack simulation its
  ``control`` table);
* ``gains.<law>.<field>``: one law's gain only;
* ``experiment.<key>``: a key of the experiment profile (``experiment.moment.peak_nm``);
* ``rig.<key>``: a key of the rig profile (``rig.limits.u_max_nm``);
* ``mock.<key>``: a key of the mock backend (``[backend]`` of the rig profile:
  ``mock.plant.gimbal.coulomb_nm``, ``mock.encoders.encoders.0.noise_counts``);
* ``sim.<key>``: a field of the backpack simulation (:class:`~rig.sim.simulate.SimConfig`:
  ``sim.asymmetry_rad``).

VALUES is a list ``a,b,c``, an evenly spaced grid ``low:high:count`` (``low:high:count:log``
for a geometric one), or, for ``--random`` only, a range ``low:high`` (``low:high:log``) to
draw from. Every value of every axis, and then every point of the plan, is validated by the
profiles' own pydantic models before any run starts, so an unknown key or a value out of
range is one line (exit code 2) naming the ``--set``, the key and what is allowed.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.errors import ConfigError

#: A swept value: what a TOML value may be.
Value = bool | int | float | str

#: The key prefixes ``--set`` takes, with what they reach.
PREFIXES: dict[str, str] = {
    "control": "a control parameter of the law being run ([gains.<law>] / the simulation's "
               "control)",
    "gains": "gains.<law>.<field>: one law's gain",
    "experiment": "a key of the experiment profile",
    "rig": "a key of the rig profile",
    "mock": "a key of the mock backend ([backend] of the rig profile)",
    "sim": "a field of the backpack simulation (sim:backpack)",
}

#: The backpack simulation as a sweep target.
BACKPACK = "sim:backpack"

#: Largest ``--max-runs``.
MAX_RUNS_LIMIT = 1_000_000


def parse_value(text: str) -> Value:
    """``text`` as a TOML-like scalar: an int, a float, ``true``/``false``, else the string."""
    t = text.strip()
    low = t.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return t


@dataclass(frozen=True)
class Axis:
    """One swept key.

    Attributes:
        key: Where the value goes (see the module docstring).
        text: The values as given (for error lines).
        values: The grid's values; None for a range that only ``--random`` can draw from.
        low: The range's low end (``low:high[:count]``), else None.
        high: Its high end.
        log: Geometric spacing (and log-uniform draws).
    """

    key: str
    text: str
    values: tuple[Value, ...] | None
    low: float | None = None
    high: float | None = None
    log: bool = False

    def draw(self, rng: random.Random) -> Value:
        """One random value: a uniform (log-uniform) draw from the range, else one of the list."""
        if self.low is not None and self.high is not None:
            if self.log:
                return math.exp(rng.uniform(math.log(self.low), math.log(self.high)))
            return rng.uniform(self.low, self.high)
        if not self.values:
            raise ConfigError(f"command line: --set {self.key}={self.text}: no values")
        return rng.choice(self.values)


def _number(text: str, what: str, option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"command line: --set {option}: {what} {text!r} is not a number") \
            from None
    if not math.isfinite(v):
        raise ConfigError(f"command line: --set {option}: {what} {text!r} is not finite")
    return v


def parse_axis(text: str) -> Axis:
    """One ``--set KEY=VALUES``.

    Raises:
        ConfigError: No ``=``, an unknown prefix, or values that do not parse (one line).
    """
    key, sep, spec = text.partition("=")
    key, spec = key.strip(), spec.strip()
    if not sep or not key:
        raise ConfigError(f"command line: --set {text!r}: give KEY=VALUES, e.g. "
                          "control.k_uns_tau=1,5,20 or mock.plant.gimbal.coulomb_nm=0:0.3:7")
    return axis_from(key, spec, f"{key}={spec}")


def axis_from(key: str, spec: str | Sequence[Value], option: str) -> Axis:
    """The axis of ``key`` from its values: a list, or the text of ``--set`` after the ``=``.

    Raises:
        ConfigError: An unknown prefix, or values that do not parse (one line).
    """
    prefix = key.split(".", 1)[0]
    if prefix not in PREFIXES or "." not in key or key.endswith("."):
        raise ConfigError(f"command line: --set {option}: unknown key {key!r}: a key starts "
                          f"with one of {', '.join(p + '.' for p in PREFIXES)} (e.g. "
                          "control.k_uns_tau, mock.plant.gimbal.coulomb_nm)")
    if not isinstance(spec, str):
        values = tuple(spec)
        if not values:
            raise ConfigError(f"command line: --set {option}: an empty list of values")
        return Axis(key, option, _same_kind(values))
    if ":" in spec and "," not in spec:
        parts = spec.split(":")
        log = parts[-1].strip().lower() == "log"
        if log:
            parts = parts[:-1]
        if len(parts) not in (2, 3):
            raise ConfigError(f"command line: --set {option}: a range is low:high (for "
                              "--random) or low:high:count, with :log for a geometric one")
        lo = _number(parts[0], "low end", option)
        hi = _number(parts[1], "high end", option)
        if log and (lo <= 0 or hi <= 0):
            raise ConfigError(f"command line: --set {option}: a :log range needs low and high "
                              "above 0")
        if len(parts) == 2:
            return Axis(key, option, None, lo, hi, log)
        try:
            n = int(parts[2])
        except ValueError:
            raise ConfigError(f"command line: --set {option}: count {parts[2]!r} is not a "
                              "whole number") from None
        if n < 1:
            raise ConfigError(f"command line: --set {option}: count {n}: an empty grid "
                              "(allowed: 1 or more)")
        if n == 1:
            grid = [lo]
        elif log:
            grid = [lo * (hi / lo) ** (i / (n - 1)) for i in range(n)]
        else:
            grid = [lo + (hi - lo) * i / (n - 1) for i in range(n)]
        return Axis(key, option, tuple(round(v, 12) for v in grid), lo, hi, log)
    values = tuple(parse_value(v) for v in spec.split(",") if v.strip())
    if not values:
        raise ConfigError(f"command line: --set {option}: no values (an empty grid)")
    return Axis(key, option, _same_kind(values))


def _same_kind(values: tuple[Value, ...]) -> tuple[Value, ...]:
    """Ints among floats become floats (one column type in sweep.parquet)."""
    nums = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    if len(nums) == len(values) and any(isinstance(v, float) for v in nums):
        return tuple(float(v) for v in values)
    return values


# ------------------------------------------------------------------------------ applying


def _set_path(data: dict[str, Any], path: list[str], value: Value, where: str) -> None:
    """Put ``value`` at ``path`` in nested ``data`` (tables made as needed; ``0`` indexes)."""
    node: Any = data
    for i, part in enumerate(path):
        last = i == len(path) - 1
        if isinstance(node, list | tuple):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"{where}: {'.'.join(path[:i + 1])}: no item {part} (the "
                                  f"list has {len(node)})")
            idx = int(part)
            if isinstance(node, tuple):
                raise ConfigError(f"{where}: {'.'.join(path[:i])}: cannot be changed item by "
                                  "item")
            if last:
                node[idx] = value
            else:
                node[idx] = dict(node[idx]) if isinstance(node[idx], dict) else node[idx]
                node = node[idx]
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"{where}: {'.'.join(path[:i])} is a value, not a table")
        if last:
            node[part] = value
        else:
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            elif isinstance(nxt, list):
                nxt = node[part] = [dict(x) if isinstance(x, dict) else x for x in nxt]
            node = nxt


# ------------------------------------------------------------------------------ targets


@dataclass(frozen=True)
class ExperimentTarget:
    """An experiment profile on a mock rig profile.

    Attributes:
        name: The experiment's name (a column of sweep.parquet).
        exp_data: The experiment profile as read (its ``name`` filled in).
        exp_path: Where it came from.
        rig_data: The rig profile as read (its ``name`` filled in).
        rig_path: Where it came from.
    """

    name: str
    exp_data: dict[str, Any]
    exp_path: Path
    rig_data: dict[str, Any]
    rig_path: Path

    kind = "experiment"

    def controllers(self) -> list[str]:
        """The profile's own laws (``controllers``), when ``--controller`` is not given."""
        from rig.config import ExperimentProfile, validate

        return list(validate(ExperimentProfile, self.exp_data, str(self.exp_path)).controllers)

    def check_controller(self, name: str) -> None:
        """Raises ConfigError when ``name`` is not a law the run path knows.

        A built-in, or a plugin law (an entry point of ``cmg_rig.laws`` or ``module:Class``,
        :func:`rig.control.plugins.resolve_law`), loaded here once so that a plugin that does
        not load stops the sweep before any run; the workers resolve it again by name.
        """
        from rig.config import CONTROLLERS

        if name in CONTROLLERS:
            return
        from rig.control.plugins import resolve_law

        try:
            resolve_law(name)
        except ConfigError as err:
            raise ConfigError(f"command line: --controller = {name!r}: {err}") from err

    def build(self, values: dict[str, Value], controller: str, seed: int | None, *,
              steady_start: bool, duration_s: float | None, out: Path, label: str) -> Any:
        """The :class:`~rig.experiments.request.RunRequest` of one run.

        Raises:
            ConfigError: A value the profiles' models refuse (one line naming the profile's
                file, ``label`` and the key).
        """
        from rig.config import ExperimentProfile, RigProfile, validate
        from rig.experiments.law_adapter import check_gains
        from rig.experiments.request import RunRequest

        exp_d, rig_d = copy.deepcopy(self.exp_data), copy.deepcopy(self.rig_data)
        exp_src, rig_src = f"{self.exp_path} {label}", f"{self.rig_path} {label}"
        for key, v in values.items():
            prefix, _, rest = key.partition(".")
            path = rest.split(".")
            if prefix == "control":
                _set_path(exp_d, ["gains", controller, *path], v, exp_src)
            elif prefix == "gains":
                _set_path(exp_d, ["gains", *path], v, exp_src)
            elif prefix == "experiment":
                _set_path(exp_d, path, v, exp_src)
            elif prefix == "rig":
                _set_path(rig_d, path, v, rig_src)
            elif prefix == "mock":
                backend = rig_d.setdefault("backend", {"kind": "mock"})
                if isinstance(backend, dict) and backend.get("kind", "mock") != "mock":
                    raise ConfigError(f"{rig_src}: key {key}: the rig profile's backend is "
                                      f"{backend.get('kind')!r}; a sweep runs on the mock")
                _set_path(rig_d, ["backend", *path], v, rig_src)
            else:
                raise ConfigError(f"command line: --set {key}: the key is for "
                                  f"{PREFIXES[prefix]}, not for experiment {self.name!r}")
        exp = validate(ExperimentProfile, exp_d, exp_src)
        rig = validate(RigProfile, rig_d, rig_src)
        if rig.backend_kind != "mock":
            raise ConfigError(f"{self.rig_path}: a sweep runs on the mock (the rig profile's "
                              "backend is kind = \"hardware\"); use --rig mock")
        duration = exp.duration_s if duration_s is None else duration_s
        rig = rig.with_mock_run(seed, [])
        rig = rig.with_pendulum_experiment(exp.balance, exp_src, duration)
        check_gains(exp, rig, exp_src, [controller])
        if steady_start:
            rig = rig.with_steady_start(exp.start_angle_rad, f"{rig_src} --steady-start")
        return RunRequest(
            experiment=exp, experiment_path=self.exp_path, rig=rig, rig_path=self.rig_path,
            controllers=[controller], backend="mock", lockstep=True, duration_s=duration,
            seed=getattr(rig.backend, "seed", 0), out=out)


@dataclass(frozen=True)
class BackpackTarget:
    """The paper's N = 2 simulation on a falling human (``rig sim backpack``)."""

    name: str = "backpack"

    kind = "sim"

    def controllers(self) -> list[str]:
        """The paper's pair: SW + Wie and DSR."""
        return ["sw-wie", "dsr"]

    def check_controller(self, name: str) -> None:
        """Raises ConfigError when ``name`` is not a law of the simulation."""
        from rig.sim.cli import SIM_LAWS

        if name not in SIM_LAWS:
            raise ConfigError(f"command line: --controller = {name!r}: allowed for "
                              f"{BACKPACK}: {', '.join(SIM_LAWS)}")

    def build(self, values: dict[str, Value], controller: str, seed: int | None, *,
              steady_start: bool, duration_s: float | None, out: Path, label: str) -> Any:
        """The :class:`~rig.sim.simulate.SimConfig` of one run.

        Raises:
            ConfigError: A value the model refuses (one line naming ``label`` and the key).
        """
        from rig.config import validate
        from rig.control.params import TABLE_I_SIM
        from rig.sim.simulate import SimConfig

        src = f"{BACKPACK} {label}"
        data: dict[str, Any] = {"controller": controller, "seed": seed}
        if duration_s is not None:
            data["duration_s"] = duration_s
        for key, v in values.items():
            prefix, _, rest = key.partition(".")
            path = rest.split(".")
            if prefix == "control":
                data.setdefault("control", TABLE_I_SIM.model_dump())
                _set_path(data, ["control", *path], v, src)
            elif prefix == "sim":
                if path[0] == "control":
                    data.setdefault("control", TABLE_I_SIM.model_dump())
                _set_path(data, path, v, src)
            else:
                raise ConfigError(f"command line: --set {key}: the key is for "
                                  f"{PREFIXES[prefix]}; {BACKPACK} takes sim.<field> and "
                                  "control.<field>")
        return validate(SimConfig, data, src)


Target = ExperimentTarget | BackpackTarget


def load_target(name: str, rig: str) -> Target:
    """The target a name gives: ``sim:backpack`` or an experiment profile on ``rig``.

    Raises:
        ConfigError: No such profile, or a profile that does not load.
    """
    if name.strip() in (BACKPACK, "backpack") and not Path(name).suffix:
        return BackpackTarget()
    from rig.config import read_toml, resolve_profile, safe_name
    from rig.config.experiment import ExperimentProfile
    from rig.config.loading import validate

    exp_path = resolve_profile(name)
    exp_data = read_toml(exp_path)
    exp_data.setdefault("name", safe_name(exp_path.stem))
    exp = validate(ExperimentProfile, exp_data, str(exp_path))
    rig_path = resolve_profile(rig, prefix="rig-")
    rig_data = read_toml(rig_path)
    rig_data.setdefault("name", rig_path.stem.removeprefix("rig-")[:64] or "rig")
    return ExperimentTarget(exp.name, exp_data, exp_path, rig_data, rig_path)


# ------------------------------------------------------------------------------ the plan


@dataclass(frozen=True)
class Job:
    """One run of a sweep.

    Attributes:
        index: Its place in the plan (stable: a resumed sweep finds it by this).
        target: What runs.
        controller: The law.
        seed: The seed (None: the profile's; for the simulation: along α).
        values: The swept values of this run, by key.
    """

    index: int
    target: Target
    controller: str
    seed: int | None
    values: dict[str, Value]

    def label(self) -> str:
        """``--set a=1 b=2`` for error lines and the console."""
        vals = " ".join(f"{k}={_show(v)}" for k, v in self.values.items())
        return f"with --set {vals}" if vals else "(no --set)"


def _show(v: Value) -> str:
    return f"{v:.6g}" if isinstance(v, float) else str(v)


@dataclass(frozen=True)
class SweepSpec:
    """Everything a sweep was asked for.

    Attributes:
        targets: The experiment names (or ``sim:backpack``), in order.
        rig: The rig profile of the experiments.
        controllers: The laws (None: each target's own).
        axes: The ``--set`` axes.
        seeds: The seeds (``(None,)``: the profile's own).
        random: ``--random N``: N random points instead of the grid (0: the grid).
        random_seed: Seed of those draws.
        steady_start: The mock starts at the steady rotor speed and the start angle.
        duration_s: The profile's duration (None: the profile's).
        max_runs: Most runs the plan may have.
    """

    targets: tuple[str, ...]
    rig: str = "mock"
    controllers: tuple[str, ...] | None = None
    axes: tuple[Axis, ...] = ()
    seeds: tuple[int | None, ...] = (None,)
    random: int = 0
    random_seed: int = 0
    steady_start: bool = False
    duration_s: float | None = None
    max_runs: int = 10_000

    def fingerprint(self) -> str:
        """A short hash of the spec: the same sweep, the same folder (so it resumes)."""
        d = {"targets": self.targets, "rig": self.rig, "controllers": self.controllers,
             "axes": [(a.key, a.values, a.low, a.high, a.log) for a in self.axes],
             "seeds": self.seeds, "random": self.random, "random_seed": self.random_seed,
             "steady_start": self.steady_start, "duration_s": self.duration_s}
        text = json.dumps(d, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:10]

    def describe(self) -> dict[str, Any]:
        """The spec as JSON data (``sweep.json``)."""
        return {"targets": list(self.targets), "rig": self.rig,
                "controllers": None if self.controllers is None else list(self.controllers),
                "set": {a.key: a.text.partition("=")[2] or a.text for a in self.axes},
                "seeds": list(self.seeds), "random": self.random,
                "random_seed": self.random_seed, "steady_start": self.steady_start,
                "duration_s": self.duration_s, "max_runs": self.max_runs,
                "fingerprint": self.fingerprint()}


def points(spec: SweepSpec) -> list[dict[str, Value]]:
    """The swept values of every point: the grid's product, or ``spec.random`` draws.

    Raises:
        ConfigError: An axis is a range without a count and there is no ``--random``.
    """
    if spec.random:
        rng = random.Random(spec.random_seed)
        return [{a.key: a.draw(rng) for a in spec.axes} for _ in range(spec.random)]
    for a in spec.axes:
        if a.values is None:
            raise ConfigError(f"command line: --set {a.text}: a range without a count is for "
                              "--random N; give low:high:count for the grid")
    grids = [a.values or () for a in spec.axes]
    return [dict(zip([a.key for a in spec.axes], combo, strict=True))
            for combo in itertools.product(*grids)]


@dataclass
class Plan:
    """The runs of a sweep, validated.

    Attributes:
        spec: What was asked for.
        jobs: Every run, in order.
        targets: The loaded targets by name.
    """

    spec: SweepSpec
    jobs: list[Job]
    targets: dict[str, Target] = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        """The swept keys, in order."""
        return [a.key for a in self.spec.axes]


def make_plan(spec: SweepSpec, check: Callable[[Job], None] | None = None) -> Plan:
    """Load the targets, lay out every run and validate each point before any runs.

    Every value of every axis is checked on its own first (the other keys at the profile's
    values), so that a bad value names its ``--set``; then every point (each combination of
    values, per target and law) as the run will build it.

    Raises:
        ConfigError: An unknown key, a value out of range, an empty grid, more runs than
            ``spec.max_runs`` (one line each).
    """
    if not spec.targets:
        raise ConfigError("command line: no experiment given")
    if not 1 <= spec.max_runs <= MAX_RUNS_LIMIT:
        raise ConfigError(f"command line: --max-runs = {spec.max_runs}: allowed: 1 to "
                          f"{MAX_RUNS_LIMIT}")
    if spec.random < 0:
        raise ConfigError(f"command line: --random = {spec.random}: allowed: 1 or more (0: "
                          "the grid)")
    if not spec.seeds:
        raise ConfigError("command line: --seeds: no seeds (an empty grid)")
    seen: set[str] = set()
    for a in spec.axes:
        if a.key in seen:
            raise ConfigError(f"command line: --set {a.key}: given twice")
        seen.add(a.key)
    targets = {name: load_target(name, spec.rig) for name in dict.fromkeys(spec.targets)}
    pts = points(spec)
    laws = {name: (list(spec.controllers) if spec.controllers else t.controllers())
            for name, t in targets.items()}
    n = len(pts) * sum(len(v) for v in laws.values()) * len(spec.seeds)
    if n == 0:
        raise ConfigError("command line: the sweep has no runs (an empty grid)")
    if n > spec.max_runs:
        raise ConfigError(f"command line: the sweep has {n} runs ({len(pts)} points × laws × "
                          f"{len(spec.seeds)} seeds): allowed: up to --max-runs = "
                          f"{spec.max_runs}")
    for name, t in targets.items():
        for c in laws[name]:
            t.check_controller(c)
    tmp = Path("/nonexistent-sweep-check")
    seed0 = spec.seeds[0]
    for name, t in targets.items():
        for c in laws[name]:
            for a in spec.axes:  # each value on its own: the error names its --set
                ends: tuple[Value, ...] = (() if a.low is None or a.high is None
                                           else (a.low, a.high))
                for v in a.values or ends:
                    one = Job(0, t, c, seed0, {a.key: v})
                    t.build(one.values, c, seed0, steady_start=spec.steady_start,
                            duration_s=spec.duration_s, out=tmp,
                            label=f"with --set {a.key}={_show(v)}")
    jobs: list[Job] = []
    validated: set[tuple[str, str, str]] = set()
    for name, t in targets.items():
        for p in pts:
            for c in laws[name]:
                fp = (name, c, json.dumps(p, sort_keys=True, default=str))
                for s in spec.seeds:
                    job = Job(len(jobs), t, c, s, p)
                    if fp not in validated:
                        validated.add(fp)
                        t.build(p, c, s, steady_start=spec.steady_start,
                                duration_s=spec.duration_s, out=tmp, label=job.label())
                        if check is not None:
                            check(job)
                    jobs.append(job)
    return Plan(spec, jobs, targets)
