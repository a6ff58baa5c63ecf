"""Expert demonstrations: an immutable container and validated ``.npz`` I/O.

Axes: M episodes, T time steps, N agents, D observation features.

File format (version 3; versions 1 and 2, which store ``obs`` and ``next_obs`` in full and of
which 1 has no mask, still load): an ``.npz`` archive (compressed or not) holding

- ``actions`` [M,T,N,2] float32 (v, omega), ``states`` [M,T,N,4] float32 (x, y, phi, v),
  ``truncated`` [M,T] bool;
- optionally ``mask`` [M,T,N] bool: False where a transition is not to be learned from (a tracked
  animal missing at t or t + 1); ``flat()`` leaves those rows out;
- ``meta``: a 0-d unicode array holding a JSON object (see ``META_FIELDS``), so the
  file loads with ``allow_pickle=False``;
- the observations in one of the ``LAYOUTS``, named by a 0-d unicode ``layout`` entry:
  ``"full"`` (the default without one, as in versions 1 and 2): ``obs`` and ``next_obs``
  [M,T,N,D] float32; ``"shifted"``: ``obs`` and ``final_obs`` [M,N,D] float32, with
  ``next_obs[:, t] = obs[:, t + 1]`` and ``next_obs[:, -1] = final_obs``; ``"rebuilt"``:
  ``final_obs`` alone, ``obs`` being the observations that the scenario's own environment
  (``envs.make`` of the meta's scenario, n_agents, n_neighbours and env_params) computes from
  ``states`` (``observe_states``).

At a time-limit truncation (``truncated[m, t]``), ``next_obs[m, t]`` is the last
observation of the episode before the reset, not the first one of the next episode.

``save_demos`` writes version 3, compressed, in the most compact layout that gives back the very
same bits: ``"rebuilt"`` for demonstrations recorded from a simulator (checked by rebuilding them
before writing), else ``"shifted"`` where next_obs is obs shifted (tracks), else ``"full"``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import numbers
import os
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np

import psairl_jax
from psairl_jax.io import atomic_write

FORMAT_VERSION = 3
READABLE_VERSIONS = (1, 2, 3)  # version 2 added the optional mask, version 3 the compact layouts

ARRAY_NAMES = ("obs", "actions", "next_obs", "states", "truncated")
OPTIONAL_ARRAYS = ("mask",)
# version 3: layout -> the observation arrays a file of that layout holds (and no other)
LAYOUTS = {"full": ("obs", "next_obs"), "shifted": ("obs", "final_obs"), "rebuilt": ("final_obs",)}
OBS_MEMBERS = ("obs", "next_obs", "final_obs")
# a rebuilt file's states [M*T, N, 4] are observed in batches of at most this many agent pairs
REBUILD_PAIRS = 2**24


class DemosError(ValueError):
    """A demonstrations file or container is invalid; the message is one sentence for people."""


class EnvMismatchError(DemosError):
    """Demonstrations recorded with other environment parameters than the ones they are loaded for."""


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool | np.bool_)


def _is_real(x: Any) -> bool:
    # Integers are finite by definition (and math.isfinite overflows on huge ones).
    return _is_int(x) or (isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_) and math.isfinite(x))


def _is_str(x: Any) -> bool:
    return isinstance(x, str)


def _is_env_params(x: Any) -> bool:
    # Booleans are allowed here: env params may carry flags (e.g. a torus boundary).
    return isinstance(x, dict) and all(
        isinstance(k, str) and (isinstance(v, bool) or _is_real(v)) for k, v in x.items()
    )


# Required meta fields: name -> (check, description used in error messages).
META_FIELDS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "format_version": (_is_int, "an integer"),
    "scenario": (_is_str, "a string"),
    "n_agents": (_is_int, "an integer"),
    "n_neighbours": (_is_int, "an integer"),
    "obs_size": (_is_int, "an integer"),
    "env_params": (_is_env_params, "an object of finite numbers"),
    "seed": (_is_int, "an integer"),
    "expert_score": (lambda x: x is None or _is_real(x), "a finite number or null"),
    "package_version": (_is_str, "a string"),
    "source": (_is_str, "a string"),
}


def _check_arrays(arrays: dict[str, np.ndarray]) -> None:
    """Raise DemosError (bare phrase, no file name) unless the five arrays are consistent.

    Expects numpy arrays: obs/next_obs [M,T,N,D], actions [M,T,N,2], states [M,T,N,4] of
    dtype float32 and truncated [M,T] bool, with M, T, N, D >= 1 and only finite values.
    """
    ndims = {"obs": 4, "actions": 4, "next_obs": 4, "states": 4, "truncated": 2}
    for name, ndim in ndims.items():
        if arrays[name].ndim != ndim:
            raise DemosError(f"'{name}' has {arrays[name].ndim} dimensions but must have {ndim}")
    for name in ("obs", "actions", "next_obs", "states"):
        if arrays[name].dtype != np.float32:
            raise DemosError(f"'{name}' has dtype {arrays[name].dtype} but must be float32")
    if arrays["truncated"].dtype != np.bool_:
        raise DemosError(f"'truncated' has dtype {arrays['truncated'].dtype} but must be bool")

    obs_shape = arrays["obs"].shape
    if min(obs_shape) < 1:
        raise DemosError(f"'obs' has shape {obs_shape} with an empty axis")
    m, t, n, _ = obs_shape
    expected = {
        "next_obs": obs_shape,
        "actions": (m, t, n, 2),
        "states": (m, t, n, 4),
        "truncated": (m, t),
    }
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            raise DemosError(
                f"'{name}' has shape {arrays[name].shape}, inconsistent with 'obs' shape {obs_shape} (expected {shape})"
            )
    for name in ("obs", "actions", "next_obs", "states"):
        if not np.isfinite(arrays[name]).all():
            raise DemosError(f"'{name}' contains NaN or infinite values")
    mask = arrays.get("mask")
    if mask is not None and (mask.dtype != np.bool_ or mask.shape != (m, t, n)):
        raise DemosError(f"'mask' must be a bool array of shape {(m, t, n)}, got {mask.dtype} {mask.shape}")
    if mask is not None and not mask.any():
        raise DemosError("'mask' leaves no transition to learn from")


def _check_version(meta: Any) -> None:
    """Raise DemosError (bare phrase) if meta declares a format version this module cannot read."""
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if _is_int(version) and version not in READABLE_VERSIONS:
        raise DemosError(
            f"format version is {version} but this version of psairl_jax reads versions 1 to {FORMAT_VERSION}"
        )


def _check_meta(meta: Any, obs_shape: tuple[int, ...]) -> None:
    """Raise DemosError (bare phrase) unless meta has every field, right types and matches obs [M,T,N,D]."""
    if not isinstance(meta, dict):
        raise DemosError(f"meta must be a JSON object, not {type(meta).__name__}")
    _check_version(meta)
    missing = [k for k in META_FIELDS if k not in meta]
    if missing:
        raise DemosError("meta is missing the fields " + ", ".join(f"'{k}'" for k in missing))
    for key, (check, description) in META_FIELDS.items():
        if not check(meta[key]):
            raise DemosError(f"meta field '{key}' must be {description}, not {meta[key]!r}")
    _, _, n, d = obs_shape
    if meta["n_agents"] != n:
        raise DemosError(f"meta says n_agents={meta['n_agents']} but the arrays hold {n} agents")
    if meta["obs_size"] != d:
        raise DemosError(f"meta says obs_size={meta['obs_size']} but the observations have {d} features")


@dataclasses.dataclass(frozen=True, eq=False, repr=False)
class Demonstrations:
    """Expert transitions of a swarm, validated on construction.

    Attributes:
      obs: [M,T,N,D] float32 observations.
      actions: [M,T,N,2] float32 actions (v, omega).
      next_obs: [M,T,N,D] float32 next observations; at a truncation, the episode's final observation.
      states: [M,T,N,4] float32 physical states (x, y, phi, v) at the time of ``obs``.
      truncated: [M,T] bool, True where the episode was cut by its time limit after that step.
      meta: provenance and shape information; see ``META_FIELDS`` and ``make_meta``.
      mask: [M,T,N] bool or None (every transition valid): False for transitions not to learn from.

    Equality compares every array bitwise (dtype, shape and bytes) and meta with ``==``.
    """

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    states: np.ndarray
    truncated: np.ndarray
    meta: dict
    mask: np.ndarray | None = None

    def __post_init__(self):
        # Accept jax or numpy arrays; store numpy so the container is host data.
        for name in ARRAY_NAMES + (("mask",) if self.mask is not None else ()):
            object.__setattr__(self, name, np.asarray(getattr(self, name)))
        object.__setattr__(self, "meta", dict(self.meta) if isinstance(self.meta, dict) else self.meta)
        try:
            validate(self)
        except DemosError as e:
            raise DemosError(f"Invalid demonstrations: {e}.") from None

    @property
    def n_episodes(self) -> int:
        return self.obs.shape[0]

    @property
    def n_steps(self) -> int:
        return self.obs.shape[1]

    @property
    def n_agents(self) -> int:
        return self.obs.shape[2]

    @property
    def obs_size(self) -> int:
        return self.obs.shape[3]

    def flat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All agents' valid transitions as one batch (parameter sharing folds N into the batch).

        Returns:
          obs [R, D], actions [R, 2], next_obs [R, D] (numpy), R = M*T*N without a mask, else the
          number of True mask entries (rows in [M, T, N] order, masked ones left out).
        """
        d = self.obs_size
        flat = self.obs.reshape(-1, d), self.actions.reshape(-1, 2), self.next_obs.reshape(-1, d)
        if self.mask is None:
            return flat
        keep = self.mask.reshape(-1)
        return tuple(x[keep] for x in flat)

    def flat_episode_ids(self) -> np.ndarray:
        """The episode index [R] of each row of `flat()` (the same rows, masked ones left out)."""
        m, t, n = self.obs.shape[:3]
        ids = np.repeat(np.arange(m), t * n)
        return ids if self.mask is None else ids[self.mask.reshape(-1)]

    def subset(self, n_episodes: int) -> Demonstrations:
        """The first ``n_episodes`` episodes (views, not copies); meta is unchanged."""
        if not _is_int(n_episodes) or not 1 <= n_episodes <= self.n_episodes:
            raise DemosError(
                f"Cannot take {n_episodes!r} demonstration episodes: there are {self.n_episodes} "
                f"(choose 1 to {self.n_episodes})."
            )
        mask = None if self.mask is None else self.mask[:n_episodes]
        return dataclasses.replace(self, mask=mask, **{name: getattr(self, name)[:n_episodes] for name in ARRAY_NAMES})

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Demonstrations):
            return NotImplemented
        a, b = self.mask, other.mask
        same_mask = (a is None and b is None) or (a is not None and b is not None and _bitwise_equal(a, b))
        return (
            self.meta == other.meta
            and same_mask
            and all(_bitwise_equal(getattr(self, name), getattr(other, name)) for name in ARRAY_NAMES)
        )

    __hash__ = None  # arrays are mutable, so instances are not hashable

    def __repr__(self) -> str:
        return (
            f"Demonstrations(M={self.n_episodes}, T={self.n_steps}, N={self.n_agents}, D={self.obs_size}, "
            f"scenario={self.meta.get('scenario')!r}, source={self.meta.get('source')!r})"
        )


def _bitwise_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def validate(demos: Demonstrations) -> None:
    """Raise DemosError (a bare phrase without file name) unless ``demos`` is consistent."""
    arrays = {name: getattr(demos, name) for name in ARRAY_NAMES}
    _check_arrays({**arrays, "mask": demos.mask})
    _check_meta(demos.meta, arrays["obs"].shape)


def _json_number(name: str, value: Any) -> bool | int | float:
    # Works for Python, numpy and 0-d jax scalars alike.
    arr = np.asarray(value)
    if arr.ndim != 0 or arr.dtype.kind not in "biuf":
        raise DemosError(f"env_params['{name}'] must be a scalar number, not {value!r}.")
    return arr.item()


def make_meta(
    scenario: str,
    n_agents: int,
    n_neighbours: int,
    obs_size: int,
    env_params: dict,
    seed: int,
    expert_score: float | None,
    source: str,
) -> dict:
    """Meta dict for ``Demonstrations``, with format and package versions filled in.

    Numbers are converted to plain Python types (numpy or jax scalars accepted) so the
    dict is JSON-serialisable and round-trips through a file unchanged.
    """
    return {
        "format_version": FORMAT_VERSION,
        "scenario": str(scenario),
        "n_agents": int(n_agents),
        "n_neighbours": int(n_neighbours),
        "obs_size": int(obs_size),
        "env_params": {str(k): _json_number(str(k), v) for k, v in env_params.items()},
        "seed": int(seed),
        "expert_score": None if expert_score is None else float(expert_score),
        "package_version": psairl_jax.__version__,
        "source": str(source),
    }


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """True if float32 arrays ``a`` and ``b`` hold the same bits (0.0 and -0.0 differ, unlike ==)."""
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


def _simulator_check(meta: dict) -> None:
    """Raise DemosError (a phrase) unless ``meta`` names a simulator that can rebuild its observations.

    That is ``envs.make`` of the meta's scenario, n_agents, n_neighbours and every ``EnvParams``
    field of its env_params (all of them, so that a later change of a default cannot change the
    rebuilt observations), with the default static settings (neighbour search), observing
    ``obs_size`` features.
    """
    from psairl_jax import envs

    scenario, recorded = meta["scenario"], meta["env_params"]
    if scenario not in envs.SCENARIOS:
        raise DemosError(f"scenario {scenario!r} has no simulator to rebuild the observations with")
    if set(recorded) != set(envs.PARAM_FIELDS):
        raise DemosError(
            "meta env_params must name exactly the parameters "
            + ", ".join(envs.PARAM_FIELDS)
            + " to rebuild the observations"
        )
    try:
        env, _ = envs.make(scenario, n_agents=meta["n_agents"], n_neighbours=meta["n_neighbours"], **recorded)
    except (ValueError, TypeError, OverflowError) as e:
        raise DemosError(f"the environment to rebuild the observations with cannot be built ({e})") from None
    if env.obs_size != meta["obs_size"]:
        raise DemosError(
            f"meta says obs_size={meta['obs_size']} but the {scenario} environment observes {env.obs_size}"
        )


@functools.lru_cache(maxsize=8)
def _observer(scenario: str, n_agents: int, n_neighbours: int, env_params: tuple):
    """The jitted observation of a batch of states (cached: one compile per environment and process).

    Returns f(states [B, N, 4], omega [B, N]) -> obs [B, N, D]. The parameters are constants of the
    program, as in ``pipeline.collect_demos``'s, so that XLA treats them alike.
    """
    import jax
    import jax.numpy as jnp

    from psairl_jax import envs
    from psairl_jax.envs.swarm import EnvState

    env, params = envs.make(scenario, n_agents=n_agents, n_neighbours=n_neighbours, **dict(env_params))

    def observe(x):
        s, omega = x
        return env.observe(EnvState(s[:, :2], s[:, 2], s[:, 3], omega, jnp.zeros((), jnp.int32)), params)

    # bounded batches: the dense neighbour search holds N x N pairs per state
    batch = max(1, REBUILD_PAIRS // (n_agents * n_agents))
    return jax.jit(lambda s, omega: jax.lax.map(observe, (s, omega), batch_size=min(batch, s.shape[0])))


def observe_states(meta: dict, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The observations [M,T,N,D] float32 the simulator of ``meta`` makes of ``states``, in one jitted pass.

    states [M,T,N,4] (x, y, phi, v) and actions [M,T,N,2] float32 as in a Demonstrations; the
    turn rate an observation shows is the one executed the step before (``actions[:, t - 1, :, 1]``,
    0 at an episode's start, as ``SwarmEnv.init_state`` has it). Raises DemosError (a phrase) when
    meta names no simulator (see ``_simulator_check``).
    """
    _simulator_check(meta)
    m, t, n, _ = states.shape
    omega = np.zeros((m, t, n), np.float32)
    omega[:, 1:] = actions[:, :-1, :, 1]
    f = _observer(meta["scenario"], meta["n_agents"], meta["n_neighbours"], tuple(sorted(meta["env_params"].items())))
    obs = f(states.reshape(m * t, n, 4), omega.reshape(m * t, n))
    return np.array(obs, np.float32).reshape(m, t, n, -1)  # a writable host copy, like a loaded array


def _compact_layout(demos: Demonstrations) -> str:
    """The most compact of ``LAYOUTS`` that gives back ``demos``' obs and next_obs bit for bit.

    "rebuilt" when ``observe_states`` reproduces obs exactly (demonstrations recorded from the
    simulator that meta names, with its default settings), else "shifted" when every next_obs but
    the last of an episode is the next obs, else "full".
    """
    if not _bits_equal(demos.next_obs[:, :-1], demos.obs[:, 1:]):
        return "full"
    try:
        rebuilt = observe_states(demos.meta, demos.states, demos.actions)
    except DemosError:
        return "shifted"
    return "rebuilt" if _bits_equal(rebuilt, demos.obs) else "shifted"


def save_demos(path: str | os.PathLike, demos: Demonstrations) -> None:
    """Validate ``demos`` and write it atomically to ``path`` (a compressed .npz; no suffix is added).

    The file is format version 3 (meta's ``format_version`` says so whatever ``demos.meta`` held),
    in the most compact layout that loads back the same bits (``_compact_layout``). The archive is
    written with ``psairl_jax.io.atomic_write`` (a synced temporary file renamed over ``path``), so
    readers never see a partial file.
    """
    name = os.fspath(path)
    if not isinstance(demos, Demonstrations):
        raise DemosError(f"Cannot save {type(demos).__name__} to {name}: expected Demonstrations.")
    try:
        validate(demos)  # arrays are mutable, so check again what is actually written
        meta = {**demos.meta, "format_version": FORMAT_VERSION}  # the version describes the file written
        meta_text = json.dumps(meta, allow_nan=False, default=_json_default, sort_keys=True)
    except DemosError as e:
        raise DemosError(f"Refusing to write invalid demonstrations to {name}: {e}.") from None
    except (TypeError, ValueError) as e:
        raise DemosError(f"Refusing to write {name}: meta is not JSON-serialisable ({e}).") from None

    directory = os.path.dirname(os.path.abspath(name))
    if not os.path.isdir(directory):
        raise DemosError(f"Cannot write demonstrations file {name}: directory {directory} does not exist.")
    if os.path.isdir(name):
        raise DemosError(f"Cannot write demonstrations file {name}: it is a directory.")
    layout = _compact_layout(demos)
    kept = ("actions", "states", "truncated") + (("mask",) if demos.mask is not None else ())
    arrays = {n: getattr(demos, n) for n in kept + tuple(k for k in ("obs", "next_obs") if k in LAYOUTS[layout])}
    if "final_obs" in LAYOUTS[layout]:
        arrays["final_obs"] = demos.next_obs[:, -1]
    try:
        atomic_write(
            name, lambda f: np.savez_compressed(f, **arrays, layout=np.array(layout), meta=np.array(meta_text))
        )
    except OSError as e:
        raise DemosError(f"Could not write demonstrations file {name}: {e.strerror or e}.") from None


def _read_member(zf: zipfile.ZipFile, member: str, key: str) -> np.ndarray:
    """Read one .npy member, refusing object arrays and checking the member's CRC."""
    # The header is read first so that nothing is unpickled or allocated on a header's word alone.
    with zf.open(member) as fp:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise DemosError(f"'{key}' uses unsupported .npy format version {version[0]}.{version[1]}")
        if dtype.hasobject:
            raise DemosError(f"'{key}' is a pickled object array, which is never loaded for safety")
        if math.prod(shape) * dtype.itemsize > zf.getinfo(member).file_size:
            raise DemosError(f"'{key}' declares shape {shape} but holds fewer bytes than that needs")
    with zf.open(member) as fp:
        array = np.lib.format.read_array(fp, allow_pickle=False)
        # A corrupt header can make numpy stop early; reading to the end makes zipfile check the CRC.
        if fp.read(1):
            raise DemosError(f"'{key}' holds more data than its header declares")
    return array


def _text(array: np.ndarray, key: str) -> str:
    """The string a 0-d unicode member holds; DemosError (a phrase) for any other array."""
    if array.ndim != 0 or array.dtype.kind != "U":
        raise DemosError(f"'{key}' must be a 0-d unicode string, not a {array.dtype} array of shape {array.shape}")
    return str(array[()])


def _read_npz(f) -> tuple[dict[str, np.ndarray], str | None, np.ndarray | None]:
    """From an open binary file: the arrays present of ``ARRAY_NAMES``, the mask and ``final_obs``,
    the meta text (None if absent) and the ``layout`` member as read (None if absent)."""
    if f.read(4) not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise DemosError("it is not an .npz archive")
    f.seek(0)
    with zipfile.ZipFile(f) as zf:
        members = {m[: -len(".npy")]: m for m in zf.namelist() if m.endswith(".npy")}
        names = ARRAY_NAMES + OPTIONAL_ARRAYS + ("final_obs",)
        arrays = {k: _read_member(zf, members[k], k) for k in names if k in members}
        meta = _read_member(zf, members["meta"], "meta") if "meta" in members else None
        layout = _read_member(zf, members["layout"], "layout") if "layout" in members else None
    return arrays, None if meta is None else _text(meta, "meta"), layout


def _expand(arrays: dict[str, np.ndarray], layout: str, meta: Any) -> None:
    """Fill in ``arrays``' obs and next_obs [M,T,N,D] from a "shifted" or "rebuilt" file's members, in place.

    Raises DemosError (a bare phrase) for members whose shapes or values do not fit together, and,
    for "rebuilt", for a meta that names no simulator; ``final_obs`` [M,N,D] is removed.
    """
    final = arrays.pop("final_obs")
    if final.ndim != 3:
        raise DemosError(f"'final_obs' has {final.ndim} dimensions but must have 3")
    if layout == "shifted":
        obs = arrays["obs"]
        if obs.ndim != 4 or min(obs.shape) < 1:
            raise DemosError(f"'obs' has shape {obs.shape} but must have 4 non-empty axes")
        reference, shape = "obs", obs.shape
    else:
        states, actions = arrays["states"], arrays["actions"]
        if states.ndim != 4 or states.shape[-1] != 4 or min(states.shape) < 1:
            raise DemosError(f"'states' has shape {states.shape} but must be [M,T,N,4] with no empty axis")
        if actions.shape != states.shape[:3] + (2,):
            raise DemosError(
                f"'actions' has shape {actions.shape}, inconsistent with 'states' shape {states.shape} "
                f"(expected {states.shape[:3] + (2,)})"
            )
        for name in ("states", "actions"):
            if not np.isfinite(arrays[name]).all():
                raise DemosError(f"'{name}' contains NaN or infinite values")
        reference, shape = "states", states.shape[:3] + final.shape[-1:]
    m, _, n, d = shape
    if final.shape != (m, n, d):
        raise DemosError(
            f"'final_obs' has shape {final.shape}, inconsistent with '{reference}' shape {shape} (expected {(m, n, d)})"
        )
    if not np.isfinite(final).all():
        raise DemosError("'final_obs' contains NaN or infinite values")
    if layout == "rebuilt":
        _check_meta(meta, shape)  # the observations are rebuilt from what meta says
        arrays["obs"] = observe_states(meta, arrays["states"], arrays["actions"])
    arrays["next_obs"] = np.concatenate([arrays["obs"][:, 1:], final[:, None]], axis=1)


def env_params_differences(recorded: dict, expected: dict) -> list[str]:
    """The parameters in ``expected`` that ``recorded`` lacks or holds another value of, as phrases.

    Values are compared at float32 precision: the environment computes in float32, so a value
    that went through float32 on the way into a file (0.30000001192092896) still equals 0.3.
    """
    differ = [
        f"{k} {recorded[k]:g} in the file but {expected[k]:g} in this run"
        for k in sorted(expected)
        if k in recorded and np.float32(recorded[k]) != np.float32(expected[k])
    ]
    missing = sorted(set(expected) - set(recorded))
    return differ + ([f"no value recorded for {', '.join(missing)}"] if missing else [])


def _reject_constant(token: str) -> None:
    raise ValueError(f"{token} is not allowed")


def load_demos(
    path: str | os.PathLike,
    *,
    scenario: str | None = None,
    n_agents: int | None = None,
    n_neighbours: int | None = None,
    obs_size: int | None = None,
    env_params: dict | None = None,
) -> Demonstrations:
    """Load and validate demonstrations written by ``save_demos`` (or any tool following the format).

    Floating arrays of another precision are converted to float32. When ``scenario``,
    ``n_agents``, ``n_neighbours`` or ``obs_size`` is given, the file must match it; when
    ``env_params`` (name -> value, e.g. ``envs.param_dict(params)``) is given, the file's
    ``env_params`` must hold each of them with the same value.

    Raises:
      EnvMismatchError: the file was recorded with other environment parameters.
      DemosError: with one sentence naming the file and the problem, for any other bad file.
    """
    name = os.fspath(path)
    if not os.path.exists(name):
        raise DemosError(f"Demonstrations file {name} does not exist.")
    if os.path.isdir(name):
        raise DemosError(f"Demonstrations file {name} is a directory, not an .npz file.")
    if not os.path.isfile(name):  # a FIFO or device would block or stream instead of being read
        raise DemosError(f"Demonstrations file {name} is not a regular file.")
    try:
        # Opened apart from the parsing below so that only failures of open() read as I/O errors.
        f = open(name, "rb")
    except OSError as e:
        raise DemosError(f"Demonstrations file {name} could not be read: {e.strerror or e}.") from None
    try:
        with f:
            arrays, meta_text, layout_member = _read_npz(f)
    except DemosError as e:
        raise DemosError(f"Demonstrations file {name} is unusable: {e}.") from None
    except Exception as e:
        # zipfile, zlib and numpy raise many exception types for corrupt or truncated bytes.
        detail = " ".join(str(e).split())  # one line, whatever the library put in its message
        raise DemosError(
            f"Demonstrations file {name} is corrupt or truncated ({type(e).__name__}: {detail})."
        ) from None

    def invalid(problem: str) -> DemosError:
        return DemosError(f"Demonstrations file {name} is invalid: {problem}.")

    meta = None
    if meta_text is not None:
        try:
            meta = json.loads(meta_text, parse_constant=_reject_constant)
        except (ValueError, RecursionError) as e:
            raise invalid(f"meta is not valid JSON ({e})") from None
        try:
            _check_version(meta)  # the version decides how the rest is read, so it comes first
        except DemosError as e:
            raise invalid(str(e)) from None
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if _is_int(version) and version >= 3:
        try:
            layout = "full" if layout_member is None else _text(layout_member, "layout")
        except DemosError as e:
            raise invalid(str(e)) from None
        if layout not in LAYOUTS:
            raise invalid(f"'layout' is {layout!r}, not one of {', '.join(map(repr, LAYOUTS))}")
    else:  # versions 1 and 2 are read as they always were: every array in full, nothing else
        layout = "full"
        arrays.pop("final_obs", None)
    stored = LAYOUTS[layout]
    needed = [k for k in ARRAY_NAMES + ("final_obs",) if k in stored or k not in OBS_MEMBERS]
    missing = [k for k in needed if k not in arrays] + (["meta"] if meta_text is None else [])
    if missing:
        raise invalid("missing " + ", ".join(f"'{k}'" for k in missing))
    extra = [k for k in OBS_MEMBERS if k in arrays and k not in stored]
    if extra:
        raise invalid(f"it holds {', '.join(map(repr, extra))}, which the layout {layout!r} does not store")

    for key in ("obs", "actions", "next_obs", "states", "final_obs"):
        if key not in arrays:
            continue
        if arrays[key].dtype.kind != "f":
            raise invalid(f"'{key}' has dtype {arrays[key].dtype} but must be floating point")
        arrays[key] = arrays[key].astype(np.float32, copy=False)
    try:
        if layout != "full":
            _expand(arrays, layout, meta)
        _check_arrays(arrays)
        _check_meta(meta, arrays["obs"].shape)
    except DemosError as e:
        raise invalid(str(e)) from None

    expected = {
        "scenario": scenario,
        "n_agents": n_agents,
        "n_neighbours": n_neighbours,
        "obs_size": obs_size,
    }
    for key, want in expected.items():
        if want is not None and meta[key] != want:
            raise DemosError(f"Demonstrations file {name} has {key}={meta[key]!r} but {want!r} is expected.")
    if env_params is not None:
        differ = env_params_differences(meta["env_params"], env_params)
        if differ:
            raise EnvMismatchError(
                f"Demonstrations file {name} was recorded with other environment parameters ({'; '.join(differ)})."
            )
    return Demonstrations(**arrays, meta=meta)
