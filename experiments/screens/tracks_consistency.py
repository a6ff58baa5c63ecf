"""Does the arena reproduce the recording? A diagnosis of the tracks job (issue 24 item 2).

    python experiments/screens/tracks_consistency.py --data FILE[@FPS] [--data ...] --out FILE.json

(@FPS: the frame rate of a plain array, which carries none; the tracks job's --fps.)

For every measured transition of the training part (tracks.part_kinematics: valid[t, i]), the
arena's dynamics step the recorded frame t with the recorded action (v_t, omega_t) and the result is
compared with the recorded frame t + 1: the position error in the data's units (body lengths), and
how often the action box (the 99th-percentile v_max and omega_max the policy and BC are clipped to)
changed the step. Then the observations: the arena's observation of the state it stepped to against
the demonstrations' next observation (that of the recorded frame t + 1), feature group by group.
A policy cannot reproduce what the arena cannot: errors here bound every method's distance from the
data.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from psairl_jax.envs.swarm import clip_action
from psairl_jax.tracks.options import TracksOptions
from psairl_jax.tracks_pipeline import build_arena, park_absent, prepare_tracks


def check(path: str, options: TracksOptions, n_neighbours: int = 10) -> dict:
    data = prepare_tracks(path, options)
    env, params, _ = build_arena(data, n_neighbours, options.episode_steps)
    kin = data.train
    frames = park_absent(kin.frames, kin.present, params)  # [T, N, 5], absent individuals parked
    acts = jnp.asarray(kin.actions, jnp.float32)  # [T-1, N, 2]

    @jax.jit
    def step(frame, a):
        nxt = env.dynamics(env.state_from_array(frame), a, params)
        return nxt.pos, env.observe(nxt, params)

    pos_next, obs = jax.vmap(step)(jnp.asarray(frames[:-1], jnp.float32), acts)
    valid = np.asarray(kin.valid, bool)
    err = np.linalg.norm(np.asarray(pos_next) - kin.positions[1:], axis=-1)[valid]
    clipped = np.any(np.asarray(clip_action(acts, params)) != np.asarray(acts), axis=-1)[valid]
    v, w = np.asarray(acts[..., 0])[valid], np.asarray(acts[..., 1])[valid]
    # the demonstrations' next observation: that of the recorded frame t + 1 (data.observe_part)
    demo_next = np.asarray(env.observe_frames(jnp.asarray(frames[1:], jnp.float32), params))[valid]
    diff = np.abs(np.asarray(obs)[valid] - demo_next)  # [R, D]
    d = diff.shape[-1]
    own = slice(d - 5, d - 3)  # (v / v_max, omega / omega_max); then the 3 wall features
    return {
        "data": os.path.basename(path),
        "individuals": int(data.n_agents),
        "transitions": int(valid.sum()),
        "position_error": {
            "median": float(np.median(err)),
            "p99": float(np.percentile(err, 99)),
            "max": float(err.max()),
            "share_above_0.01": float(np.mean(err > 0.01)),
        },
        "action_box_clipped_share": float(clipped.mean()),
        "clipped_error_median": float(np.median(err[clipped])) if clipped.any() else None,
        "speed_at_or_above_v_max_share": float(np.mean(v >= float(params.v_max))),
        "turn_beyond_omega_max_share": float(np.mean(np.abs(w) >= float(params.omega_max))),
        "next_observation": {  # the arena's after the recorded action against the demonstrations' next one
            "own_speed_turn_median_abs_difference": float(np.median(diff[:, own])),
            "own_speed_turn_p90_abs_difference": float(np.percentile(diff[:, own], 90)),
            "neighbour_median_abs_difference": float(np.median(diff[:, : d - 5])),
            "walls_median_abs_difference": float(np.median(diff[:, d - 3 :])),
        },
        "units": data.clean.units,
        "v_max": float(params.v_max),
        "omega_max": float(params.omega_max),
        "dt": float(data.clean.dt),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python experiments/screens/tracks_consistency.py", description=__doc__)
    ap.add_argument("--data", action="append", required=True, help="a tracking file[@fps] (repeat for several)")
    ap.add_argument("--out", required=True, help="JSON file to write")
    a = ap.parse_args(argv)
    rows = []
    for item in a.data:
        path, _, fps = item.partition("@")
        rows.append(check(path, TracksOptions(fps=float(fps)) if fps else TracksOptions()))
    with open(a.out, "w", encoding="utf-8") as f:
        json.dump({"rows": rows}, f, indent=1)
    for r in rows:
        print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
