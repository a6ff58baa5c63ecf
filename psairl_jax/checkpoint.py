"""Training checkpoints: a thin wrapper over orbax-checkpoint's ``CheckpointManager``.

Each step directory holds three items: ``state`` (the pytree, via ``StandardSave``),
``config`` and ``extra`` (JSON, e.g. metrics). Orbax writes a step into
``<step>.orbax-checkpoint-tmp`` and renames it when complete, so a crash mid-save
leaves only a temporary directory, which is never listed as a step.

A step that cannot be read (a truncated or corrupted file) is reported in one line and set aside
as ``<step>.damaged``; ``restore`` and ``read_config`` of the latest step then fall back to the
newest readable one. Every step is deterministic, so a run resumed from there ends where it would have.
Where no readable step is left, ``NoReadableStepError`` lets a stage that can train from scratch
say so in one line and start over (`start_over_if_unreadable`).

Typed PRNG keys (``jax.random.key``) are stored as their raw ``key_data`` and wrapped
back on restore using the template's key implementation.

orbax and absl are imported lazily: they add about half a second to the start-up of
commands that never touch a checkpoint.
"""

from __future__ import annotations

import contextlib
import numbers
import os
import sys
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.faults import fault_errno
from psairl_jax.io import finite

STATE, CONFIG, EXTRA = "state", "config", "extra"


class CheckpointError(ValueError):
    """A checkpoint directory or step cannot be used; the message is one sentence for people."""


class DamagedCheckpointError(CheckpointError):
    """A step whose files cannot be read (truncated, corrupted), as opposed to one that does not fit."""


class NoReadableStepError(DamagedCheckpointError):
    """The only steps left were damaged and are set aside: nothing is left to resume from.

    A stage that can train from scratch catches it and reports `start_over` (one line) instead:
    every step is deterministic, so starting over ends where an uninterrupted run would have."""

    def __init__(self, message: str, start_over: str):
        super().__init__(message)
        self.start_over = start_over


@contextlib.contextmanager
def start_over_if_unreadable(report: Callable[[str], None] | None = None):
    """Run a resume's reads; if they find no readable step, report `start_over` in one line and go on
    (the caller's fresh state stands) instead of failing."""
    try:
        yield
    except NoReadableStepError as e:
        (report or _warn)(e.start_over)


def _warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _drop_abandoned_reads() -> None:
    """Collect the reads a failed restore left pending now, quietly: left to the garbage collector,
    each would print its own report of the damage (already reported in one line) at some later point."""
    import gc

    hook = sys.unraisablehook
    sys.unraisablehook = lambda unraisable: None
    try:
        gc.collect()
    finally:
        sys.unraisablehook = hook


def _one_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    first = lines[0].split(" See full TensorStore details")[0] if lines else ""  # the rest is a repr
    return f"{type(e).__name__}: {first}"


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jnp.issubdtype(dtype, jax.dtypes.prng_key)


def _key_impl(x: Any):
    # key_impl needs a concrete key array; an empty one of the same dtype serves abstract leaves too.
    return jax.random.key_impl(x if isinstance(x, jax.Array) else jnp.zeros((0,), x.dtype))


def _keys_to_data(tree: Any) -> Any:
    """Replace typed key leaves [...] by their uint32 key data [..., k] (orbax stores plain arrays)."""
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _abstract(template: Any) -> Any:
    """ShapeDtypeStructs for array leaves of ``template`` (concrete or abstract); Python scalars kept."""
    import orbax.checkpoint as ocp

    def leaf(x):
        if _is_key(x):
            x = jax.random.key_data(x) if isinstance(x, jax.Array) else jax.eval_shape(jax.random.key_data, x)
        if isinstance(x, jax.Array | np.ndarray | np.generic | jax.ShapeDtypeStruct):
            return ocp.utils.to_shape_dtype_struct(x)
        return x

    return jax.tree.map(leaf, template)


def _jsonable(obj: Any, what: str) -> Any:
    """``obj`` with numpy/jax scalars and arrays turned into Python numbers and lists, tuples into lists.

    Non-finite floats become None, so the stored config and extra are strict JSON (see psairl_jax.io).
    """
    if isinstance(obj, dict):
        if not all(isinstance(k, str) for k in obj):
            raise TypeError(f"Checkpoint {what} must have string keys, got {list(obj)!r}.")
        return {k: _jsonable(v, what) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v, what) for v in obj]
    if isinstance(obj, jax.Array | np.ndarray | np.generic):
        return finite(np.asarray(obj).tolist())
    if obj is None or isinstance(obj, str | bool | numbers.Real):
        return finite(obj)
    raise TypeError(f"Checkpoint {what} must be JSON-serialisable, but holds a {type(obj).__name__}.")


class Checkpointer:
    """Save and restore ``(state, config, extra)`` by integer step in one directory.

    Every ``save`` blocks until the step is complete on disk. At most ``max_to_keep``
    steps are kept (oldest deleted first; None keeps all). Instances are context managers.
    """

    def __init__(
        self, directory: str | os.PathLike, max_to_keep: int | None = 3, report: Callable[[str], None] = _warn
    ):
        """`report` gets the one line saying that a damaged step was set aside (default: stderr)."""
        import orbax.checkpoint as ocp
        from absl import logging as absl_logging

        # Orbax reports routine events (renames, skipped saves) through absl; keep CLI output clean.
        absl_logging.set_verbosity(absl_logging.ERROR)
        if max_to_keep is not None and (isinstance(max_to_keep, bool) or not isinstance(max_to_keep, int)):
            raise TypeError(f"max_to_keep must be an int or None, not {max_to_keep!r}.")
        if max_to_keep is not None and max_to_keep < 1:
            raise ValueError(f"max_to_keep must be at least 1, not {max_to_keep}.")
        self.directory = os.path.abspath(os.fspath(directory))
        self.report = report
        try:
            os.makedirs(self.directory, exist_ok=True)
        except FileExistsError:
            raise CheckpointError(f"Checkpoint directory {self.directory} is a file, not a directory.") from None
        except OSError as e:
            raise CheckpointError(
                f"Checkpoint directory {self.directory} could not be created: {e.strerror or e}."
            ) from None
        # No cleanup of temporary directories at start-up: another process may be saving into them.
        # Handlers are registered up front so item metadata can be read before any restore.
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
            item_handlers={
                STATE: ocp.StandardCheckpointHandler(),
                CONFIG: ocp.JsonCheckpointHandler(),
                EXTRA: ocp.JsonCheckpointHandler(),
            },
        )

    def all_steps(self) -> list[int]:
        """Finished steps on disk, ascending (re-read, so saves by other processes show up)."""
        self._manager.reload()
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        """The newest finished step, or None when there is none."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def save(self, step: int, state: Any, config: dict, extra: dict | None = None) -> None:
        """Save ``state`` (a pytree) with ``config`` and ``extra`` (JSON) as ``step`` and wait until done.

        ``step`` must be newer than every saved step. Numpy/jax scalars and arrays in config
        and extra are stored as numbers and lists; ``extra=None`` is stored as ``{}``.
        """
        import orbax.checkpoint as ocp

        if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
            raise ValueError(f"Checkpoint step must be a non-negative int, not {step!r}.")
        step = int(step)
        args = ocp.args.Composite(
            **{
                STATE: ocp.args.StandardSave(_keys_to_data(state)),
                CONFIG: ocp.args.JsonSave(_jsonable(config, "config")),
                EXTRA: ocp.args.JsonSave(_jsonable({} if extra is None else extra, "extra")),
            }
        )
        latest = self.latest_step()
        if latest is not None and step <= latest:
            # Orbax would skip such a save silently (returning False); refuse loudly instead.
            raise CheckpointError(
                f"Cannot save checkpoint step {step} in {self.directory}: step {latest} is already saved there."
            )
        try:
            saved = self._manager.save(step, args=args)
            self._manager.wait_until_finished()
        except Exception as e:  # tensorstore reports a full disk as ValueError("RESOURCE_EXHAUSTED: ...")
            code = fault_errno(e)  # a full disk, no permission, a read-only file system: its name is enough
            if code is not None or isinstance(e, OSError):
                why = os.strerror(code) if code is not None else (e.strerror or str(e))
                raise CheckpointError(f"Could not write checkpoint step {step} in {self.directory}: {why}.") from e
            raise CheckpointError(
                f"Could not write checkpoint step {step} in {self.directory} ({_one_line(e)})."
            ) from e
        if not saved:
            raise CheckpointError(f"Orbax declined to save checkpoint step {step} in {self.directory}.")

    def _step(self, step: int | None) -> int:
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"Checkpoint directory {self.directory} holds no finished checkpoint.")
        if step is None:
            return steps[-1]
        if step not in steps:
            raise CheckpointError(f"Checkpoint directory {self.directory} has no step {step} (available: {steps}).")
        return step

    def _check_template(self, step: int, abstract: Any) -> None:
        """Compare leaf paths and shapes with the stored metadata before reading any array.

        Orbax would find a mismatch only midway through reading, leaving pending reads that
        later print tracebacks of their own; checking first gives one clean sentence.
        """
        import orbax.checkpoint as ocp

        where = f"Checkpoint step {step} in {self.directory}"
        try:
            stored = ocp.tree.to_flat_dict(self._manager.item_metadata(step)[STATE].tree)
        except Exception as e:
            raise DamagedCheckpointError(f"{where} is damaged: unreadable state metadata ({_one_line(e)}).") from None
        wanted = ocp.tree.to_flat_dict(abstract)
        name = lambda path: "/".join(map(str, path))
        only_stored = sorted(name(p) for p in set(stored) - set(wanted))
        only_wanted = sorted(name(p) for p in set(wanted) - set(stored))
        if only_stored or only_wanted:
            raise CheckpointError(
                f"{where} does not fit the state template: stored but not in the template "
                f"{only_stored[:5] or 'none'}, in the template but not stored {only_wanted[:5] or 'none'}."
            )
        for path, want in wanted.items():
            have_shape, want_shape = tuple(stored[path].shape), tuple(getattr(want, "shape", ()))
            if have_shape != want_shape:
                raise CheckpointError(
                    f"{where} does not fit the state template: '{name(path)}' has shape {have_shape} "
                    f"stored but {want_shape} in the template."
                )

    def _set_aside(self, step: int) -> str:
        """Rename a damaged step out of the list of steps (kept for inspection); returns its new path."""
        path = os.path.join(self.directory, str(step))
        aside, n = f"{path}.damaged", 1
        while os.path.exists(aside):
            n += 1
            aside = f"{path}.damaged{n}"
        os.rename(path, aside)
        self._manager.reload()
        return aside

    def _newest_readable(self, read: Callable[[int], Any], step: int | None) -> Any:
        """read(step), or for step None read(latest), falling back past damaged steps (each set
        aside and reported in one line) to the newest step that reads."""
        if step is not None:
            return read(self._step(step))
        while True:
            latest = self._step(None)
            try:
                return read(latest)
            except DamagedCheckpointError as e:
                _drop_abandoned_reads()
                steps = self.all_steps()
                aside = self._set_aside(latest)
                older = [s for s in steps if s < latest]
                if not older:
                    damaged = str(e).rstrip(".")
                    raise NoReadableStepError(
                        f"{damaged}; it is set aside as {aside} and no older step is left to resume from.",
                        f"warning: {damaged}; it is set aside as {os.path.basename(aside)} and no older step is "
                        "left, so this stage starts over",
                    ) from None
                self.report(
                    f"warning: {str(e).rstrip('.')}; it is set aside as {os.path.basename(aside)} and step "
                    f"{older[-1]}, the next newest, is used instead"
                )

    def restore(self, template: Any, step: int | None = None) -> tuple[Any, dict, dict]:
        """Restore ``(state, config, extra)`` of ``step`` (default: the latest readable step).

        ``template`` gives the tree structure, dtypes, shapes and shardings of ``state``: a
        concrete state (e.g. freshly initialised) or its ``jax.eval_shape``. Python scalar
        leaves come back as Python scalars, typed PRNG keys as typed keys. With step None a
        damaged latest step is set aside and reported, and the next newest one is tried.
        """
        return self._newest_readable(lambda s: self._restore(template, s), step)

    def _restore(self, template: Any, step: int) -> tuple[Any, dict, dict]:
        import orbax.checkpoint as ocp

        abstract = _abstract(template)
        self._check_template(step, abstract)
        args = ocp.args.Composite(
            **{
                STATE: ocp.args.StandardRestore(abstract),
                CONFIG: ocp.args.JsonRestore(),
                EXTRA: ocp.args.JsonRestore(),
            }
        )
        try:
            restored = self._manager.restore(step, args=args)
        except Exception as e:
            # the tree paths and shapes fit (checked above), so what fails here is the files themselves
            raise DamagedCheckpointError(
                f"Checkpoint step {step} in {self.directory} is damaged ({_one_line(e)})."
            ) from None
        if not isinstance(restored[CONFIG], dict) or not isinstance(restored[EXTRA], dict):
            raise DamagedCheckpointError(
                f"Checkpoint step {step} in {self.directory} is damaged: a config not an object."
            )
        state = jax.tree.map(
            lambda x, t: jax.random.wrap_key_data(x, impl=_key_impl(t)) if _is_key(t) else x,
            restored[STATE],
            template,
        )
        return state, restored[CONFIG], restored[EXTRA]

    def read_config(self, step: int | None = None) -> dict:
        """The config saved with ``step`` (default: the latest readable step, as for ``restore``),
        without needing a state template."""
        return self._newest_readable(self._read_config, step)

    def _read_config(self, step: int) -> dict:
        import orbax.checkpoint as ocp

        args = ocp.args.Composite(**{CONFIG: ocp.args.JsonRestore()})
        try:
            config = self._manager.restore(step, args=args)[CONFIG]
        except Exception as e:
            raise DamagedCheckpointError(
                f"Checkpoint step {step} in {self.directory} is damaged: unreadable config ({_one_line(e)})."
            ) from None
        if not isinstance(config, dict):
            raise DamagedCheckpointError(
                f"Checkpoint step {step} in {self.directory} is damaged: a config not an object."
            )
        return config

    def close(self) -> None:
        """Wait for pending work and release orbax's resources."""
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
