"""Tracked animal trajectories (idtracker.ai .npy, plain arrays, CSV) -> clean tracks -> unicycle kinematics.

Pipeline:  load_tracks(path) -> Tracks  ->  clean_tracks(...) -> CleanTracks  ->  part_kinematics(
positions, dt) per part (absent animals masked), built on tracks_to_kinematics(positions, dt) ->
(states, actions), which integrate_unicycle re-integrates exactly.

Axes: T frames, N individuals, P setup points. Angles are radians wrapped to [-pi, pi).

Accepted files (the format is told by the content, not the name):
- idtracker.ai ``.npy``: a pickled dict with ``trajectories`` [T, N, 2] (NaN = not detected),
  ``frames_per_second``, ``body_length`` and optionally ``setup_points`` {name: [P, 2]} and
  ``id_probabilities`` [T, N, 1] (read only with min_id_probability > 0); other keys are ignored.
  The pickle is read by the restricted unpickler of `tracks.unpickle`, which refuses every global
  but the few numpy arrays and plain containers need, before anything is called.
- plain numeric ``.npy`` [T, N, 2], read without pickle support; ``fps`` must be passed.
- CSV (comma, tab or semicolon separated, UTF-8) whose header names the columns ``frame, id, x, y``
  (any order, any case, extra columns ignored). Ids may be any strings; frames missing for an
  individual become NaN. ``fps`` must be passed. An optional ``track`` (``track_id``, ``tracklet``)
  column starts a new track of an id where it changes (tracks.identity).

Every problem with a file raises TracksError (a ValueError) with one sentence that names the file;
the commands turn it into exit status 2. Modules: core (containers, checks), unpickle, readers,
cleaning, identity (track breaks), kinematics (all numpy only: importing this package does not
import jax).
"""

from psairl_jax.tracks.cleaning import clean_tracks, interpolate_gaps, moving_average, split_train_test
from psairl_jax.tracks.core import BODY_LENGTH, MAX_VALUES, PX, UNITS, CleanTracks, Tracks, TracksError
from psairl_jax.tracks.kinematics import (
    PartKinematics,
    fill_absent,
    integrate_unicycle,
    part_kinematics,
    segment_frames,
    tracks_to_kinematics,
    wrap_angle,
)
from psairl_jax.tracks.readers import load_tracks
from psairl_jax.tracks.unpickle import RestrictedUnpickler, restricted_loads

__all__ = [
    "BODY_LENGTH",
    "MAX_VALUES",
    "PX",
    "UNITS",
    "CleanTracks",
    "PartKinematics",
    "RestrictedUnpickler",
    "Tracks",
    "TracksError",
    "clean_tracks",
    "fill_absent",
    "integrate_unicycle",
    "interpolate_gaps",
    "load_tracks",
    "moving_average",
    "part_kinematics",
    "restricted_loads",
    "segment_frames",
    "split_train_test",
    "tracks_to_kinematics",
    "wrap_angle",
]
