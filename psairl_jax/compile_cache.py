"""The persistent XLA compilation cache every command shares, on by default (issue 26 item 3).

`python -m psairl_jax.run` and `python -m psairl_jax.sweep` call `enable()` once their flags are
checked (`--no-compile-cache` calls `disable()` instead); the worker processes of
`engine.workers` and the seeds of a tracks job use the same directory, so a second run of the same
shapes reads its programs back instead of compiling them.

The directory: $PSAIRL_XLA_CACHE, else a cache the caller configured for jax itself
(JAX_COMPILATION_CACHE_DIR or `jax.config`), used as it is, else $XDG_CACHE_HOME/psairl_jax/xla,
else ~/.cache/psairl_jax/xla.

Concurrency: several processes may compile into the cache at once (parallel runs, a worker pool).
jax 0.10's file cache writes an entry with a plain `Path.write_bytes` (not a rename) and never
rewrites one that exists, so a reader may meet a half-written entry, and two processes writing one
key at once may leave a mix of both (entries differ from process to process: they hold the
compile time). Such an entry fails to decompress (zlib, jax's compression unless zstandard is
installed, checks a checksum), and jax then compiles the program as without a cache: the result
never changes, since a cached executable is the same program. The commands keep jax's warning
about it off the terminal. jax's size-bounded cache would lock every entry, but before each write
it reads the access time of every entry in the directory: 0.6 s per write at the 3,300 entries of
one test-suite session (measured on the loaded 2-core machine), and a user's cache grows as
large. So the cache is unbounded (`rm -r` the directory to empty it).
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
import warnings

CACHE_ENV = "PSAIRL_XLA_CACHE"
# jax's warnings when an entry cannot be read or written: it compiles instead (see above)
CACHE_WARNINGS = r"Error (reading|writing) persistent compilation cache entry"

FLAG_HELP = (
    "compile without the persistent XLA compilation cache (default: on, in $PSAIRL_XLA_CACHE, else "
    "$XDG_CACHE_HOME/psairl_jax/xla or ~/.cache/psairl_jax/xla; a second run of the same shapes skips compiling)"
)

_turned_off = False  # `disable()` was called: workers and tracks jobs stay uncached too


def directory(environ=None) -> str:
    """The cache directory (see the module docstring), created or not; `environ` defaults to os.environ.

    A process whose XLA_FLAGS force another number of host devices gets a subdirectory of its own
    (`devices<K>`): jax leaves that flag out of its cache key, so without one such a process would
    read and write the same entries as a one-device process, although XLA compiles for the CPU
    differently when the host is split into devices."""
    env = os.environ if environ is None else environ
    return _per_device_count(_base_directory(env, environ is None), env.get("XLA_FLAGS", ""))


def _base_directory(env, own_process: bool) -> str:
    if env.get(CACHE_ENV):
        return env[CACHE_ENV]
    configured = _jax_configured_dir() if own_process else env.get("JAX_COMPILATION_CACHE_DIR")
    if configured:
        return configured
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "psairl_jax", "xla")


def _per_device_count(path: str, xla_flags: str) -> str:
    """`path`, or `path/devices<K>` when `xla_flags` forces K != 1 host devices (the last such flag wins)."""
    counts = re.findall(r"--xla_force_host_platform_device_count=(\d+)", xla_flags)
    if not counts or int(counts[-1]) == 1 or os.path.basename(path) == f"devices{int(counts[-1])}":
        return path
    return os.path.join(path, f"devices{int(counts[-1])}")


def _jax_configured_dir() -> str | None:
    if "jax" in sys.modules:
        import jax

        return jax.config.jax_compilation_cache_dir
    return os.environ.get("JAX_COMPILATION_CACHE_DIR") or None


def writable(path: str) -> str | None:
    """None if `path` is (or can be made) a directory this process can write a file into, else why not."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        return e.strerror or str(e)
    return None


def enable(path: str | None = None, warn=None) -> str | None:
    """Compile through the persistent cache in `path` (default `directory()`); returns the directory,
    or None when it cannot be used: then one warning line goes to `warn` (default stderr) and jax
    compiles as it would without a cache. Nothing is compiled here."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    global _turned_off
    path = path or directory()
    problem = writable(path)
    if problem is not None:
        (warn or _stderr)(f"warning: the XLA compilation cache {path} is not writable ({problem}); running without it")
        _turned_off = True  # the workers this process starts would only warn again
        _off(jax, compilation_cache)
        return None
    _turned_off = False
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program is cached (jax's defaults skip those compiled in under 1 s), so a second run of the
    # same shapes compiles nothing: most of this package's programs compile in well under a second.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    warnings.filterwarnings("ignore", message=CACHE_WARNINGS, category=UserWarning)
    compilation_cache.reset_cache()  # the next compile opens the cache with these settings
    return path


def use(on: bool) -> str | None:
    """A command's flag: `enable()` (the default) or, for --no-compile-cache, `disable()`."""
    if on:
        return enable()
    disable()
    return None


def disable() -> None:
    """No persistent cache in this process (a directory set through the environment included), nor in
    the workers and tracks seeds it starts."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    global _turned_off
    _turned_off = True
    _off(jax, compilation_cache)


def _off(jax, compilation_cache) -> None:
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()


def for_workers() -> str | None:
    """The directory worker processes compile into: None when this process turned the cache off."""
    return None if _turned_off else directory()


def active() -> str | None:
    """The directory jax compiles into now, or None (no directory set, or the cache turned off)."""
    import jax

    if not jax.config.jax_enable_compilation_cache:
        return None
    return jax.config.jax_compilation_cache_dir or None


def ensure(warn=None) -> str | None:
    """`enable()` unless a cache is already in use or this process turned it off; returns `active()`."""
    if _turned_off:
        return None
    return active() or enable(warn=warn)


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)
