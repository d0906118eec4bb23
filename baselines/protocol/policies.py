"""Policies by name: the built-in registry and ``package.module:factory`` specs.

A factory takes the env and returns a policy with ``reset(seed=None)`` and ``act(observations:
dict) -> dict``. **Loading a policy imports and runs its code**: evaluate only code you trust.
The leaderboard itself unpickles nothing; the learned built-ins (``ppo-gains``, ``ppo-torque``)
load the committed stable-baselines3 models, which does.

A factory may carry attributes the leaderboard reads: ``privileged = True`` (it reads the true
state or parameters), ``scenario_aware = True`` (it is configured per scenario, e.g. by
``env.scenario.name``) and ``version()`` (a string that changes when what it loads besides code
changes, e.g. a model file's hash). A factory with neither marker is *blind*: it is given
:func:`env_for`'s view of the env, what a deployed controller knows (``envs.robosync.blind``). A
``module:factory`` spec is imported with the working folder importable, as ``python -m`` does, so
``--policy mypol:make`` finds ``./mypol.py``.

**A spec** is a built-in name, ``package.module:factory``, or a run folder of ``robosync train`` (a
path: ``runs/small/best``, a folder holding ``args.json``), loaded by ``agents.learned.load``. It may
carry a name, ``NAME=POLICY``; the leaderboard's row is that name, else the run folder's name
(``small`` for ``runs/small`` and its ``best/``), else the spec itself (:func:`policy_name`).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.util
import os
import re
import sys
import sysconfig
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from envs.robosync.blind import BlindEnv


@dataclass(frozen=True)
class PolicyEntry:
    """A built-in policy: its ``module:factory`` target, a line on what it is and its version.

    ``version`` changes whenever the policy's behaviour does (new gains, a fixed bug), never for a
    comment or a refactor: the leaderboard keys stored episodes by it, and the golden rollouts
    (``tests/test_golden.py``) fail when behaviour changes without a bump."""

    target: str
    description: str = ""
    version: int = 1
    suites: tuple[str, ...] = ()
    """the suites it can run (empty: every one, as every built-in now); ``robosync leaderboard --suite X``
    leaves a policy that does not list ``X`` out unless named"""
    boards: tuple[str, ...] = ()
    """the suites whose plain ``robosync leaderboard --suite X`` scores it (empty: every suite it runs): a row
    tuned for one suite (``tuned-v2``) runs on the others but is left out of their boards, silently"""


# v2 of reference, reference-no-eso, tuned, tuned-per-scenario (and ppo-gains, which drives the same controller):
# the observer's discretization is the package's own expm instead of SciPy's (OpenBLAS kernels differ by CPU);
# v2 of ppo-torque (and ppo-gains): the models act through the portable float64 Actor, not torch's CPU kernels.
# Records move in the last digits; the old ones stay in the store under v1. tuned and tuned-per-scenario also have
# new gains (issue 15: tuned on train seeds with a margin to divergence, chosen on dev).
# v3 of tuned and tuned-per-scenario: gains re-tuned under the speed cap (80 rad/s over 440 train seeds per scenario)
# that replaced the margin from 50 rad/s (issue 15).
# v4 of tuned-per-scenario: nine of its eleven sets are guarded sets (robosync tune --per-scenario --guarded), run
# under agents.adaptive's torque-limit guard as their gains.json's "controller" says; paper and saturated keep v3's
# fixed sets (issue 15).
# tuned's set v5 (gains.json, by its hash): one set under the guard with the prioritized allocation (issue 15).
BUILTIN = {
    "reference": PolicyEntry("agents.reference:make", description="the paper's observer-based controller", version=2),
    "reference-no-eso": PolicyEntry("agents.reference:make_no_eso", description="ablation: eta^ = 0", version=2),
    "zero": PolicyEntry("agents.classical:make_zero", description="zero torque (the floor)"),
    # pd v2, oracle v3: eq. (6) through the controller's own coupled_reference (a sum of K_ij (y_i - y_j) instead
    # of deg y - K y): 2 of pd's 80 test records and 13 of the oracle's differ, in the last digits of a metric
    "pd": PolicyEntry("agents.classical:make_pd", description="PD + nominal gravity compensation", version=2),
    "oracle": PolicyEntry(
        "agents.classical:make_oracle", description="computed torque on the true state and model", version=3
    ),
    "oracle-v2": PolicyEntry(
        "agents.classical:make_oracle_v2",
        description="the oracle with gains chosen on suite v2's train seeds (per joint count), cancelling the ripple",
        boards=("v2",),
    ),
    # ppo-gains v3: a new model, in the tuner's space (agents/space.py) under the torque guard, zero action =
    # adaptive's quiet set; v2 (gains = the paper's x 4^a) stays in the store under v2
    "ppo-gains": PolicyEntry(
        "agents.learned:make_ppo_gains",
        description="PPO, per-robot gains of the reference controller (learned; a model per joint count)",
        version=3,
    ),
    # ppo-gains-lag: ppo-gains warm-started with delayed weighted in its mixture and the torque-swings column (issue 31);
    # a v1 row only (trained on v1's 2-joint scenarios; its 3-joint scenarios keep ppo-gains' 3-link model)
    "ppo-gains-lag": PolicyEntry(
        "agents.learned:make_ppo_gains_lag",
        description="ppo-gains warm-started on suite v1 with delayed weighted, seeing its torque swings (learned)",
        boards=("v1",),
    ),
    # ppo-torque v3: a new model, cloned from pd (DAgger) on feature set 2 (a low-passed velocity, K-weighted sums)
    "ppo-torque": PolicyEntry(
        "agents.learned:make_ppo_torque",
        description="joint torques from positions (learned: pd cloned with DAgger; a model per joint count)",
        version=3,
    ),
    # dagger-adaptive: adaptive distilled into a torque MLP (DAgger, integral features, 4 frames; no RL) (issue 31);
    # a row of v0's and v1's boards (a model per joint count; not trained or scored on suite v2)
    "dagger-adaptive": PolicyEntry(
        "agents.learned:make_dagger_adaptive",
        description="joint torques from positions (learned: adaptive distilled with DAgger, no controller inside; a "
        "model per joint count)",
        boards=("v0", "v1"),
    ),
    "ppo-residual": PolicyEntry(
        "agents.learned:make_ppo_residual",
        description="PPO, a bounded torque added to the reference controller's (learned; a model per joint count)",
    ),
    "tuned": PolicyEntry(
        "agents.tuned:make",
        description="the reference controller, one gain set tuned on train seeds, chosen on dev (as its file says: fixed"
        " or under the torque guard)",
        version=3,
    ),
    "tuned-v2": PolicyEntry(
        "agents.tuned:make_v2",
        description="the reference controller, one gain set tuned on suite v2's train seeds (real sensors, actuators "
        "and networks), chosen on its dev seeds, under the torque guard",
        boards=("v2",),
    ),
    "tuned-per-scenario": PolicyEntry(
        "agents.tuned:make_per_scenario",
        description="one tuned gain set per scenario, fixed or under the torque guard",
        version=4,
    ),
    # adaptive v2: the guard's torque prediction through coupled_reference and mass_matrix (compiled, libm)
    # instead of NumPy (einsum, np.cos, np.exp: CPU-dependent last bits); records move in the last digits
    "adaptive": PolicyEntry(
        "agents.adaptive:make",
        description="a hand-written gain scheduler: noise regime + torque-limit guard (blind)",
        version=2,
    ),
    "ppo-gains-v2": PolicyEntry(
        "agents.learned:make_ppo_gains_v2",
        description="PPO, per-robot gains of the reference controller, fine-tuned on suite v2's train seeds from "
        "ppo-gains around adaptive-v2's quiet set, the network's message ages in its view (a model per joint count)",
        boards=("v2",),
    ),
    "adaptive-v2": PolicyEntry(
        "agents.adaptive:make_v2",
        description="adaptive's rule with its regime sets re-tuned on suite v2's train seeds, chosen on its dev seeds",
        boards=("v2",),
    ),
}
"""Built-in policy names -> entries; ``reference`` is the one every score is relative to."""


def runs_on(name: str, suite: str) -> bool:
    """Whether the built-in ``name`` runs every scenario of ``suite``."""
    return not BUILTIN[name].suites or suite in BUILTIN[name].suites


def builtins_for(suite: str) -> list[str]:
    """The built-in policies of ``suite``'s board: those that run every scenario of it and are not a row of
    other suites' boards only (``PolicyEntry.boards``), in the registry's order."""
    return [name for name, entry in BUILTIN.items() if runs_on(name, suite) and (not entry.boards or suite in entry.boards)]


RUN_LOADER = "agents.learned:load"
"""what loads a run folder of ``robosync train``: ``load(folder) -> factory``"""
NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]*")
"""what a policy's own name (``NAME=POLICY``) may be: no ``=``, ``:`` or path separator"""
CHECKPOINTS = ("best",)
"""sub-folders of a run folder that hold a checkpoint: named after the run folder above them"""


def split_name(spec: str) -> tuple[str | None, str]:
    """``NAME=POLICY`` -> ``(NAME, POLICY)``; a spec without a name -> ``(None, spec)``."""
    name, sep, rest = spec.partition("=")
    return (name, rest) if sep and NAME.fullmatch(name) else (None, spec)


def is_run_folder(target: str) -> bool:
    """Whether ``target`` (a spec without its name) means a folder: a path with a separator, or a folder
    of the working folder holding a run's ``args.json``."""
    return os.sep in target or "/" in target or (Path(target) / "args.json").is_file()


def run_folder(spec: str) -> str | None:
    """The run folder a spec loads (as given), None for a module's factory or a built-in."""
    target = split_name(spec)[1] if isinstance(spec, str) else ""
    return target if target and target not in BUILTIN and is_run_folder(target) else None


def policy_name(spec: str) -> str:
    """The leaderboard row of ``spec``: its ``NAME=``, else a run folder's name (the folder above a
    ``best/`` checkpoint), else the spec itself.

    >>> policy_name("small=runs/a/best"), policy_name("runs/small/best"), policy_name("mypol:make")
    ('small', 'small', 'mypol:make')
    """
    name, target = split_name(spec)
    if name:
        return name
    if run_folder(spec) is None:
        return target
    folder = Path(os.path.normpath(target))
    return folder.parent.name if folder.name in CHECKPOINTS and folder.parent.name else folder.name


def resolve(spec: str) -> str:
    """The ``module:factory`` target of a built-in name or a spec (a run folder's: :data:`RUN_LOADER`);
    ValueError for anything else, suggesting ``module:make`` where ``module`` is importable."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a policy must be a built-in name or 'package.module:factory', got {spec!r}")
    name, target = split_name(spec)
    if name in BUILTIN and target != name:
        raise ValueError(f"policy {spec!r}: {name!r} is a built-in policy's name; give {target!r} another name")
    if target in BUILTIN:
        return BUILTIN[target].target
    _refuse_a_file(spec, target)
    if run_folder(spec):
        return RUN_LOADER
    module, sep, attr = target.partition(":")
    if not sep or not module or not attr.isidentifier():
        hint = f"did you mean '{target}:make'? (a module {target!r} exists; name its factory after ':'); " if (
            not sep and _importable(target)) else ""  # fmt: skip
        raise ValueError(f"unknown policy {spec!r}; {hint}built-in policies: {', '.join(BUILTIN)}; or a factory as "
                         "'package.module:factory', or a run folder of robosync train (runs/NAME/best)")  # fmt: skip
    return target


def _refuse_a_file(spec: str, target: str) -> None:
    """ValueError for a policy given as its ``.py`` file (``mypol.py``, ``./mypol.py:make``), naming the
    ``module:factory`` it means: a file path would otherwise be read as a run folder, or as no policy."""
    file, _, attr = target.partition(":")
    if not file.endswith(".py") or Path(file).is_dir():
        return
    parts = Path(os.path.normpath(file)).with_suffix("").parts
    relative = all(part.isidentifier() for part in parts)  # a module path from the working folder
    meant = f"'{'.'.join(parts) if relative else parts[-1]}:{attr or 'make'}'"
    where = "the working folder is importable" if relative else f"run from {os.path.dirname(file) or '.'}"
    raise ValueError(f"policy {spec!r}: a policy is named by its module, not its file: did you mean {meant}? "
                     f"({where})")  # fmt: skip


def _importable(module: str) -> bool:
    """Whether ``module`` could be imported (from the working folder too), without importing it."""
    if not all(part.isidentifier() for part in module.split(".")):
        return False
    _working_folder_importable()
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a parent package that is missing or fails
        return False


def load_policy(spec: str) -> Callable:
    """The factory ``make(env) -> policy`` for a built-in name or a ``package.module:factory`` spec.

    Imports the module, which **runs its code**: load only policies you trust. Raises ValueError
    naming the valid built-ins for an unknown name, and saying why for a failed import or a
    missing or non-callable factory."""
    target = resolve(spec)
    module_name, _, attr = target.partition(":")
    folder = run_folder(spec)
    if folder is not None and not Path(folder).is_dir():
        raise ValueError(f"policy {spec!r}: no folder {folder}; expected a run folder of robosync train "
                         "(holding args.json and model.zip or actor.npz)")  # fmt: skip
    if split_name(spec)[1] not in BUILTIN:
        _working_folder_importable()
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import-time failure of user code: say which, why and where
        if debugging():
            raise
        raise ValueError(f"cannot import policy module {module_name!r} (from {spec!r}): {failure(exc)}") from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        found = "not found" if factory is None else f"not callable ({type(factory).__name__})"
        raise ValueError(f"policy factory {attr!r} in module {module_name!r} is {found}; expected make(env) -> policy")
    return factory(folder) if folder is not None else factory


def _working_folder_importable() -> None:
    """Put the working folder first on ``sys.path`` if it is not there (as ``python -m`` does);
    spawned worker processes inherit the parent's ``sys.path``."""
    cwd = os.getcwd()
    if not any(os.path.abspath(p or os.curdir) == cwd for p in sys.path):
        sys.path.insert(0, cwd)


@dataclass(frozen=True)
class Policy:
    """A loaded policy and what the leaderboard records of it (see :func:`describe`)."""

    spec: str
    factory: Callable
    version: str
    privileged: bool
    scenario_aware: bool
    name: str = ""
    """its leaderboard row (:func:`policy_name`)"""


def policy_version(spec: str, factory: Callable) -> str:
    """The version under which results of ``spec`` are stored. A built-in: ``v<N>``
    (``PolicyEntry.version``), with ``+<hash>`` of its factory's ``version()`` if it has one.
    Another spec: ``version-<hash>`` of its factory's ``version()``, else ``source-<hash>`` of the
    module file the spec names (any edit of that file re-scores it). Never a hash of a package:
    a comment elsewhere re-scores nothing."""
    own = getattr(factory, "version", None)
    own = hashlib.sha256(str(own()).encode()).hexdigest()[:16] if callable(own) else None
    builtin = split_name(spec)[1]
    if builtin in BUILTIN:
        return f"v{BUILTIN[builtin].version}" + (f"+{own}" if own else "")
    if own:
        return f"version-{own}"
    module = sys.modules[resolve(spec).partition(":")[0]]
    source = getattr(module, "__file__", None)
    if not source or not os.path.isfile(source):
        raise ValueError(f"policy {spec!r}: its module has no source file to hash; give the factory a version()")
    return "source-" + hashlib.sha256(Path(source).read_bytes()).hexdigest()[:16]


def describe(spec: str) -> Policy:
    """Load ``spec`` once and read its version and markers."""
    factory = load_policy(spec)
    return Policy(spec, factory, policy_version(spec, factory), bool(getattr(factory, "privileged", False)),
                  bool(getattr(factory, "scenario_aware", False)), policy_name(spec))  # fmt: skip


def is_blind(factory: Callable) -> bool:
    """Whether a factory declares neither ``privileged`` nor ``scenario_aware``."""
    return not (getattr(factory, "privileged", False) or getattr(factory, "scenario_aware", False))


def env_for(factory: Callable, env):
    """What ``factory`` is called with: ``env`` itself for a privileged or scenario-aware factory, else
    its :class:`~envs.robosync.blind.BlindEnv` (the agents, their spaces and the deployed scenario:
    ``n_robots, control_dt, torque_limit, t_on, coupling_array, nominal``)."""
    return BlindEnv(env) if is_blind(factory) else env


def is_privileged(spec: str) -> bool:
    """Whether a policy reads privileged state: its factory's ``privileged`` attribute (False when
    absent), for built-ins and specs alike. Imports the module."""
    return bool(getattr(load_policy(spec), "privileged", False))


# --- a policy's own errors -------------------------------------------------------------------------
_ROOT = Path(__file__).resolve().parents[2]
NOT_THE_POLICY = (*(str(_ROOT / p) + os.sep for p in ("envs", "agents", "baselines")),
                  *{os.path.join(sysconfig.get_paths()[k], "") for k in ("stdlib", "platstdlib", "purelib", "platlib")})  # fmt: skip
"""folders whose frames are robosync's or a library's, never a user policy's own line"""


def debugging() -> bool:
    """Whether errors should surface with their full traceback (``--debug`` or ROBOSYNC_DEBUG=1)."""
    return os.environ.get("ROBOSYNC_DEBUG", "") not in ("", "0")


def where(exc: BaseException) -> str | None:
    """``path:line`` of the last traceback frame of ``exc`` in the policy's own code (outside robosync
    and the installed libraries; a SyntaxError's own file and line), relative to the working folder
    when inside it; None when no frame is the policy's (the env rejected an action, say)."""
    if isinstance(exc, SyntaxError) and exc.filename and exc.lineno:
        frames = [(exc.filename, exc.lineno)]
    else:
        frames = [(f.filename, f.lineno) for f in traceback.extract_tb(exc.__traceback__)]
    own = [(f, n) for f, n in frames if not f.startswith("<") and not os.path.abspath(f).startswith(NOT_THE_POLICY)]
    if not own:
        return None
    path, line = own[-1]
    rel = os.path.relpath(path)
    return f"{path if rel.startswith(os.pardir) else rel}:{line}"


def failure(exc: BaseException) -> str:
    """What a record's ``error`` says of an exception: ``Type: message (at path:line)``."""
    at = where(exc)
    return f"{type(exc).__name__}: {exc}" + (f" (at {at})" if at else "")


class PolicyFailed(Exception):
    """A policy's own code raised; the message is one line naming the policy, the error and its line."""


@contextlib.contextmanager
def blamed(spec: str, context: str):
    """Turn an exception of the body (a policy's code) into :class:`PolicyFailed` naming ``spec``
    and ``context`` (e.g. ``on paper seed 0``); under :func:`debugging` it passes unchanged."""
    try:
        yield
    except Exception as exc:
        if debugging():
            raise
        raise PolicyFailed(f"policy {spec} failed {context}: {failure(exc)}") from exc


class Blamed:
    """``policy`` whose ``reset`` and ``act`` raise :class:`PolicyFailed` (see :func:`blamed`)."""

    def __init__(self, policy, spec: str, context: str):
        self.policy, self.spec, self.context = policy, spec, context

    def reset(self, seed=None):
        with blamed(self.spec, self.context):
            return self.policy.reset(seed=seed)

    def act(self, observations):
        with blamed(self.spec, self.context):
            return self.policy.act(observations)
