"""The tracks job's report: results over seeds (mean and spread), the verdict, summary.md and the figures.

Spread: the sample standard deviation over seeds (ddof = 1; null for one seed). A difference
between two methods "exceeds the spread" when their mean +- std intervals do not overlap, i.e. the
difference of the means is larger than the sum of the two standard deviations.
"""

from __future__ import annotations

import os

import numpy as np

from psairl_jax import swarm_stats

STAT_LABELS = {
    "speed": "speed",
    "turning_rate": "turning rate",
    "nn_distance": "NN distance",
    "polarisation": "polarisation",
    "milling": "milling",
}
METHOD_LABELS = {"ps_airl": "PS-AIRL", "bc": "Behavioral cloning", "vicsek": "Vicsek (fitted)", "random": "Random"}
LEARNERS = ("ps_airl", "bc", "vicsek")  # the methods the verdict compares (random is the yardstick)


def mean_std(values) -> tuple[float | None, float | None]:
    """(mean, sample std) of the finite values; std None for fewer than 2, both None for none."""
    a = np.asarray([v for v in values if v is not None], np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None, None
    return float(a.mean()), (float(a.std(ddof=1)) if a.size > 1 else None)


def over_seeds(per_seed: list[dict], key: str) -> tuple[dict, dict]:
    """{method: {stat: mean}}, {method: {stat: std}} of per_seed[i][key] ({method: {stat: value}})."""
    means: dict = {}
    stds: dict = {}
    for m in per_seed[0][key]:
        means[m], stds[m] = {}, {}
        for s in per_seed[0][key][m]:
            means[m][s], stds[m][s] = mean_std([r[key][m][s] for r in per_seed])
    return means, stds


def compare_methods(values: dict, a: str, b: str, lower_is_better: bool = True) -> dict:
    """a against b over seeds: values {method: [per-seed value]} -> mean difference (positive: a
    is better), the spread (std_a + std_b), whether the difference's size exceeds it, seeds where a wins."""
    ma, sa = mean_std(values[a])
    mb, sb = mean_std(values[b])
    if ma is None or mb is None:
        return {"better": a, "than": b, "difference": None, "spread": None, "exceeds_spread": None}
    diff = (mb - ma) if lower_is_better else (ma - mb)
    spread = None if sa is None or sb is None else sa + sb
    pairs = [(x, y) for x, y in zip(values[a], values[b], strict=True) if x is not None and y is not None]
    wins = sum((x < y) if lower_is_better else (x > y) for x, y in pairs)
    return {
        "better": a,
        "than": b,
        "difference": diff,
        "spread": spread,
        "exceeds_spread": None if spread is None else bool(abs(diff) > spread),
        "seeds_won": wins,
        "seeds": len(pairs),
    }


def verdict(values: dict, lower_is_better: bool = True) -> dict:
    """The closest method (by the mean over seeds) against the runner-up, and PS-AIRL against the others."""
    methods = [m for m in LEARNERS if m in values and mean_std(values[m])[0] is not None]
    if not methods:
        return {"closest": None}
    order = sorted(methods, key=lambda m: mean_std(values[m])[0], reverse=not lower_is_better)
    out = {"closest": order[0], "ranking": order}
    if len(order) > 1:
        out["against_runner_up"] = compare_methods(values, order[0], order[1], lower_is_better)
    if "ps_airl" in methods:
        out["ps_airl_against"] = {
            m: compare_methods(values, "ps_airl", m, lower_is_better) for m in methods if m != "ps_airl"
        }
    return out


def _pm(mean, std, digits: int = 3) -> str:
    if mean is None:
        return "n/a"
    return f"{mean:.{digits}f}" + ("" if std is None else f" ± {std:.{digits}f}")


def _sentence(c: dict, what: str) -> str:
    a, b = METHOD_LABELS[c["better"]], METHOD_LABELS[c["than"]]
    if c["difference"] is None:
        return f"{a} and {b} cannot be compared ({what})."
    gap = f"{c['difference']:.3f}"
    if c["spread"] is None:
        return f"{a} is ahead of {b} by {gap} ({what}); one seed, so no spread to compare with."
    how = "more" if c["exceeds_spread"] else "less"
    sign = "ahead of" if c["difference"] > 0 else "behind"
    return (
        f"{a} is {sign} {b} by {abs(c['difference']):.3f} ({what}), {how} than the spread over seeds "
        f"(sum of the standard deviations {c['spread']:.3f}); {a} is better in {c['seeds_won']} of "
        f"{c['seeds']} seeds."
    )


def verdict_lines(v: dict, what: str) -> list[str]:
    if v.get("closest") is None:
        return [f"No method could be scored on {what}."]
    lines = [f"Best on {what}: **{METHOD_LABELS[v['closest']]}**."]
    if "against_runner_up" in v:
        lines.append(_sentence(v["against_runner_up"], what))
    said = {frozenset((v["closest"], v["against_runner_up"]["than"]))} if "against_runner_up" in v else set()
    lines += [
        _sentence(c, what)
        for c in v.get("ps_airl_against", {}).values()
        if frozenset((c["better"], c["than"])) not in said
    ]
    return lines


def summary_markdown(results: dict) -> str:
    """Normalised W1 per statistic (mean ± std over seeds), turning-side accuracy, the verdict, raw W1."""
    norm, norm_sd = results["normalised_distances"], results["normalised_distances_std"]
    mean, mean_sd = results["mean_normalised_distance"], results["mean_normalised_distance_std"]
    stats = list(next(iter(norm.values())))
    methods = sorted([m for m in METHOD_LABELS if m in norm], key=lambda m: mean[m])
    info, turn = results["data_info"], results["turning_side"]
    k = len(results["seeds"])
    head = "| Method | " + " | ".join(STAT_LABELS.get(s, s) for s in stats)
    lines = [
        f"# Tracks: {os.path.basename(results['data'])} (N = {results['agents']}, {results['demos']} demonstration "
        f"episodes of {info['episode_steps']} steps, {k} seed{'s' if k > 1 else ''})",
        "",
        "Wasserstein-1 distance to the held-out data, divided by the random policy's (random = 1, lower is better); "
        f"mean ± std over seeds {', '.join(map(str, results['seeds']))}. Turning side: accuracy of the turning side "
        f"over {turn['horizon_s']:.3g} s ({turn['horizon_steps']} steps) on {turn['pairs']} held-out "
        f"(frame, focal animal) pairs (higher is better; chance 0.5, always the more frequent side "
        f"{turn['majority']:.3f}).",
        "",
        head + " | **mean** | turning side |",
        "|---" * (len(stats) + 3) + "|",
    ]
    acc, acc_sd = turn["accuracy"], turn["accuracy_std"]
    for m in methods:
        # random is the yardstick: exactly 1 in every seed
        cells = " | ".join("1" if m == "random" else _pm(norm[m][s], norm_sd[m][s]) for s in stats)
        side = _pm(acc.get(m), acc_sd.get(m)) if m in acc else ("0.5 (chance)" if m == "random" else "n/a")
        total = "1" if m == "random" else _pm(mean[m], mean_sd[m])
        lines.append(f"| {METHOD_LABELS[m]} | {cells} | **{total}** | {side} |")
    lines += [
        "",
        *verdict_lines(results["verdict"]["distance"], "the mean normalised distance"),
        *verdict_lines(results["verdict"]["turning_side"], "the turning side"),
        *field_lines(turn.get("by_horizon", {})),
        *zone_lines(results.get("reward_zones"), "body lengths" if info["units"] == "body_length" else "pixels"),
    ]
    raw, raw_sd = results["distances"], results["distances_std"]
    lines += [
        "",
        "Raw Wasserstein-1 distances, mean ± std over seeds (units: "
        f"{'body lengths' if info['units'] == 'body_length' else 'pixels'}, seconds, radians):",
        "",
        head + " |",
        "|---" * (len(stats) + 1) + "|",
    ]
    for m in methods:
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(_pm(raw[m][s], raw_sd[m][s], 4) for s in stats) + " |")
    miss = info["missing"]
    lines += [
        "",
        f"Data: {info['frames']} frames at {info['fps']:g} fps, {results['agents']} individuals kept "
        f"({len(info['dropped_individuals'])} dropped), subsample {info['subsample']} (dt = {info['dt']:.4g} s), "
        f"{info['train_frames']} training / {info['test_frames']} held-out frames; missing detections "
        f"{miss['raw']:.1%} in the file, {miss['after_cleaning']:.1%} after filling gaps of up to "
        f"{info['max_gap']} frames and subsampling; {info['masked_fraction']:.1%} of the demonstration "
        "transitions masked; "
        f"arena from {info['arena']}; v_max = {info['v_max']:.3g} (p{info['speed_percentile']:g} of speed), "
        f"omega_max = {info['omega_max']:.3g} rad/s (p{info['omega_percentile']:g} of |omega|).",
        f"Rollouts: {info['eval_episodes']} episodes of {info['eval_steps']} steps from held-out start frames, "
        "per seed.",
    ]
    for r in results["per_seed"]:
        vf = r["vicsek_fit"]
        lines.append(
            f"Vicsek fit, seed {r['seed']} (grid search on the training part): speed "
            f"{vf['expert_speed']:.3g}, radius {vf['align_radius']:.3g}, noise {vf['noise']:.3g}, "
            f"align rate {vf['align_rate']:.3g}, wall range {vf['wall_range']:.3g} "
            f"(score {vf['score']:.3f})."
        )
    if results.get("dropped_statistics"):
        lines.append(f"Dropped statistics (no values for some method): {', '.join(results['dropped_statistics'])}.")
    lines.append("Timings (s): " + ", ".join(f"{k_} {v:.1f}" for k_, v in results["timings_s"].items()))
    return "\n".join(lines) + "\n"


def write_plots(out: str, data, env, test_params, first: dict, stats: dict, real_stats: dict, reward, key) -> None:
    """trajectories.png (held-out data vs each method from its first start frame), histograms.png,
    reward_map_g.png (the learned reward g over the focal agent's actions on that frame; the
    others act by the deterministic PS-AIRL policy). First seed only."""
    from psairl_jax.plots import plot_histograms, plot_reward_map, plot_trajectories_side_by_side

    t0 = int(data.test_start_index[0])
    n_steps = next(iter(first.values())).shape[0] - 1
    real = data.test.positions[t0 : t0 + n_steps + 1]
    sims = {METHOD_LABELS[m]: xy for m, xy in first.items()}
    lo, hi = data.polygon.min(axis=0), data.polygon.max(axis=0)
    pad = 0.02 * float(np.max(hi - lo))
    bounds = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
    plot_trajectories_side_by_side(
        os.path.join(out, "trajectories.png"),
        real,
        sims,
        bounds,
        title="held-out data vs rollouts from its first frame",
    )
    hist = {
        STAT_LABELS[s]: {"real (held out)": real_stats[s], **{METHOD_LABELS[m]: stats[m][s] for m in stats}}
        for s in swarm_stats.STATISTICS
    }
    plot_histograms(os.path.join(out, "histograms.png"), hist, title="held-out data vs rollouts")
    if reward is not None:
        trainer, runner = reward
        from psairl_jax.evaluate import reward_map

        state = env.state_from_array(test_params.starts[0])
        dp = runner.disc_params
        others = trainer.act_fn(runner.params, runner.norm, deterministic=True)
        v, w, vals = reward_map(env, test_params, state, 0, lambda o, u, o2: trainer.reward_g(dp, o, u), others, key)
        plot_reward_map(
            os.path.join(out, "reward_map_g.png"),
            v,
            w,
            vals,
            pos=np.asarray(state.pos),
            heading=np.asarray(state.heading),
            bounds=bounds,
            focal=0,
            title="learned reward g on a held-out frame",
            label="learned g",
        )


def field_scores(per_seed: list[dict], turning) -> dict:
    """{horizon s: {"horizon_steps", "pairs", "majority", and per score (accuracy, gain, auc) {method:
    mean} and {method: std} over seeds ("accuracy_std", ...)}} from each seed's turning_side_scores."""
    out: dict = {}
    methods = list(per_seed[0].get("turning_side_scores", {}))
    for h, pairs in turning.pairs.items():
        key = f"{h:g}"
        row = {"horizon_steps": pairs.horizon, "pairs": pairs.n_pairs, "majority": pairs.majority}
        for score in ("accuracy", "gain", "auc"):
            vals = {m: [r["turning_side_scores"][m][key][score] for r in per_seed] for m in methods}
            row[score] = {m: mean_std(v)[0] for m, v in vals.items()}
            row[f"{score}_std"] = {m: mean_std(v)[1] for m, v in vals.items()}
        out[key] = row
    return out


def field_lines(by_horizon: dict) -> list[str]:
    """summary.md's table of the turning side as the field scores it (one row per method)."""
    if not by_horizon:
        return []
    hs = list(by_horizon)
    methods = list(next(iter(by_horizon.values()))["accuracy"])
    head = " | ".join(f"{h} s: accuracy | gain | AUC" for h in hs)
    lines = [
        "",
        "Turning side as the field scores it (Heras et al. 2019): accuracy at each horizon, its gain over "
        "always answering the more frequent side, and the AUC of the method's probability of turning left "
        "(PS-AIRL and BC: their Gaussian policy's, in closed form; Vicsek: its noise-free summed turn); "
        "mean ± std over seeds. Majority side: "
        + ", ".join(f"{by_horizon[h]['majority']:.3f} at {h} s ({by_horizon[h]['pairs']} pairs)" for h in hs)
        + ".",
        "",
        f"| Method | {head} |",
        "|---" * (1 + 3 * len(hs)) + "|",
    ]
    for m in methods:
        cells = []
        for h in hs:
            r = by_horizon[h]
            cells += [_pm(r[k][m], r[f"{k}_std"][m]) for k in ("accuracy", "gain", "auc")]
        lines.append(f"| {METHOD_LABELS.get(m, m)} | " + " | ".join(cells) + " |")
    return lines


def zone_lines(zones: dict | None, units: str) -> list[str]:
    """summary.md's sentence on the learned reward's zones (tracks.zones), if there are any."""
    if not zones:
        return []
    r = zones["radii"]
    say = lambda v: "none found" if v is None else f"{v:.3g}"  # noqa: E731
    return [
        "",
        f"Learned reward against one neighbour (`reward_zones.png`, {units}): repulsion radius (a farther "
        f"neighbour preferred below it, a closer one above) {say(r['repulsion'])}; attraction radius (a closer "
        f"neighbour no longer preferred beyond it) {say(r['attraction'])}; alignment radius (swimming the same "
        f"way preferred within it) {say(r['alignment'])}. Every sign change of the profiles: "
        + "; ".join(f"{k} {', '.join(f'{x:.3g}' for x in v) or 'none'}" for k, v in zones["sign_changes"].items())
        + ".",
    ]


def _summaries(stats: dict) -> dict:
    return {
        k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "n": int(v.size)} for k, v in stats.items() if v.size
    }


def build_results(s, data_path, seeds: list, per_seed: list, pooled: dict, timings: dict, metric: str) -> dict:
    """results.json: means and stds over seeds, the turning side, the verdict, the data and the settings.

    s: the job's shared state (tracks_pipeline._Job); per_seed: each seed's results; pooled: {method:
    {statistic: [samples per seed]}} of the rollouts; timings: seconds per stage."""
    from psairl_jax.envs.arena import scalar_params

    data, options, clean, job = s.data, s.options, s.data.clean, s.job
    distances, distances_sd = over_seeds(per_seed, "distances")
    normalised, normalised_sd = over_seeds(per_seed, "normalised_distances")
    methods = list(per_seed[0]["mean_normalised_distance"])
    per_mean = {m: [r["mean_normalised_distance"][m] for r in per_seed] for m in methods}
    mean_norm = {m: mean_std(v)[0] for m, v in per_mean.items()}
    acc_methods = list(per_seed[0]["turning_side_accuracy"])
    per_acc = {m: [r["turning_side_accuracy"][m] for r in per_seed] for m in acc_methods}
    pairs = s.turn_pairs
    sim_stats = {m: _summaries({k: np.concatenate(v) for k, v in st.items()}) for m, st in pooled.items()}
    return {
        "scenario": "tracks",
        "data": os.fspath(data_path),
        "agents": data.n_agents,
        "demos": s.demos.n_episodes,
        "seed": job.seed,
        "seeds": seeds,
        "metric": metric,
        "distances": distances,
        "distances_std": distances_sd,
        "normalised_distances": normalised,
        "normalised_distances_std": normalised_sd,
        "mean_normalised_distance": mean_norm,
        "mean_normalised_distance_std": {m: mean_std(v)[1] for m, v in per_mean.items()},
        "ranking": sorted(mean_norm, key=mean_norm.get),
        "turning_side": {
            "horizon_s": pairs.horizon * clean.dt,
            "horizon_steps": pairs.horizon,
            "pairs": pairs.n_pairs,
            "frames": int(pairs.frames.size),
            "chance": 0.5,
            "majority": pairs.majority,
            "accuracy": {m: mean_std(v)[0] for m, v in per_acc.items()},
            "accuracy_std": {m: mean_std(v)[1] for m, v in per_acc.items()},
            "by_horizon": field_scores(per_seed, s.turning) if hasattr(s, "turning") else {},
        },
        "verdict": {
            "distance": verdict(per_mean, lower_is_better=True),
            "turning_side": verdict(per_acc, lower_is_better=False),
        },
        "dropped_statistics": sorted({k for r in per_seed for k in r["dropped_statistics"]}),
        "real_statistics": _summaries(s.real_stats),
        "simulated_statistics": sim_stats,
        "per_seed": per_seed,
        "data_info": {
            "frames": int(clean.positions.shape[0] * clean.frame_step),
            "fps": float(clean.frame_step / clean.dt),
            "subsample": clean.frame_step,
            "dt": clean.dt,
            "units": clean.units,
            "ids": list(clean.ids),
            "dropped_individuals": list(clean.dropped),
            "missing": data.missing,
            "max_gap": options.max_gap,
            "masked_fraction": float(1.0 - s.demos.mask.mean()),
            "demo_tracks": s.demos.n_agents,  # demonstration columns: one per track (tracks.identity)
            "track_breaks": int(0 if clean.breaks is None else clean.breaks.sum()),
            "train_frames": data.train.n_frames,
            "test_frames": data.test.n_frames,
            "train_start_frames": int(data.train_starts.shape[0]),
            "test_start_frames": int(data.test_starts.shape[0]),
            "arena": data.arena_source,
            "v_max": data.v_max,
            "omega_max": data.omega_max,
            "speed_percentile": options.speed_percentile,
            "omega_percentile": options.omega_percentile,
            "episode_steps": options.episode_steps,
            "eval_steps": options.eval_steps or options.episode_steps,
            "eval_episodes": job.eval_seeds * job.eval_episodes,
        },
        "timings_s": timings,
        "config": {
            "job": job.to_dict(),
            "tracks": options.to_dict(),
            "ps_airl": s.cfg.to_dict(),
            "arena": scalar_params(s.params),
            "arena_polygon": data.polygon.tolist(),
        },
    }
