#!/usr/bin/env python3
"""Issue 37's acceptance figures, from the shipped commands only (docs/emitters.md).

  scripts/emitters_study.py --bin target/release/swarmloc --out DIR [--trials 100]

Three static emitters (common/scenarios/three-emitters.toml, `proposed`): each emitter's
final error against its error when it is the only emitter (the same seed and level, the
emitter at the same true start, the same swarm), and the agents' final error against
the one-emitter study's (the default scenario, same seeds); per level mean ± standard
error and the paired difference. The moving emitter (common/scenarios/moving-emitter.toml,
levels <= 2): its mean tracking error over the second half against its PCRB (with the
walk's process noise) and against a filter that takes it for static
(`filter.emitter_motion = "static"`, the same truth), paired. Prints Markdown tables;
keeps every command's output under DIR.
"""
import argparse
import csv
import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "common" / "scenarios"
DEFAULT = (SCEN / "default.toml").read_text()


def sh(args):
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"emitters_study: {' '.join(map(str, args))} failed: {r.stderr.strip()}")


def mean_se(v):
    n = len(v)
    m = sum(v) / n
    se = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1) / n) if n > 1 else float("nan")
    return m, se


def read_csv(p):
    with open(p) as f:
        return list(csv.DictReader(f))


def montecarlo(b, out, scenario, trials, levels, jobs):
    if not (out / "trials.csv").exists():
        sh([b, "montecarlo", "--scenario", scenario, "--methods", "proposed", "--trials", str(trials),
            "--noise", levels, "--jobs", str(jobs), "--out", out])
    return out


def alone(b, out, level, seed, e, start):
    """Emitter e of a three-emitter trial as the only emitter: its final error."""
    d = out / f"alone-{level}-{seed}-{e}"
    if not (d / "summary.json").exists():
        toml = d.parent / (d.name + ".toml")
        toml.parent.mkdir(parents=True, exist_ok=True)
        toml.write_text(f'{DEFAULT}\n[[targets]]\nid = "e{e}"\nx_m = {start[0]!r}\ny_m = {start[1]!r}\n')
        sh([b, "run", "--scenario", toml, "--method", "proposed", "--seed", str(seed),
            "--noise", str(level), "--out", d])
    return json.load(open(d / "summary.json"))["methods"][0]["final_target_err_m"]


def starts(b, out, level, seed):
    """The three emitters' true starts of trial (level, seed)."""
    d = out / f"three-{level}-{seed}"
    if not (d / "summary.json").exists():
        sh([b, "run", "--scenario", SCEN / "three-emitters.toml", "--method", "proposed", "--seed",
            str(seed), "--noise", str(level), "--ticks", "1", "--out", d])
    return [e["true_start"] for e in json.load(open(d / "summary.json"))["emitters"]]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--levels", default="0,0.5,1,2,4,6")
    ap.add_argument("--moving-levels", default="0,0.5,1,2")
    ap.add_argument("--jobs", type=int, default=os.cpu_count())
    a = ap.parse_args()
    b, out = os.path.abspath(a.bin), a.out
    out.mkdir(parents=True, exist_ok=True)
    levels = [float(x) for x in a.levels.split(",")]

    # --- three static emitters ---
    three = montecarlo(b, out / "mc-three", SCEN / "three-emitters.toml", a.trials, a.levels, a.jobs)
    one = montecarlo(b, out / "mc-one", SCEN / "default.toml", a.trials, a.levels, a.jobs)
    em = read_csv(three / "emitters.csv")
    ids = sorted({r["emitter"] for r in em})
    final3 = {(float(r["noise"]), int(r["seed"]), ids.index(r["emitter"])): float(r["final_err_m"]) for r in em}
    agent3 = {(float(r["noise"]), int(r["seed"])): float(r["agent_err_m"]) for r in read_csv(three / "trials.csv")}
    agent1 = {(float(r["noise"]), int(r["seed"])): float(r["agent_err_m"]) for r in read_csv(one / "trials.csv")}
    seeds = sorted({k[1] for k in agent3})
    keys = [(l, s, e) for l in levels for s in seeds for e in range(len(ids))]
    with ThreadPoolExecutor(a.jobs) as pool:
        st = dict(zip([(l, s) for l in levels for s in seeds],
                      pool.map(lambda k: starts(b, out / "runs", *k), [(l, s) for l in levels for s in seeds])))
        solo = dict(zip(keys, pool.map(lambda k: alone(b, out / "runs", k[0], k[1], k[2], st[(k[0], k[1])][k[2]]), keys)))
    print(f"### Three static emitters ({len(seeds)} seeds, `proposed`, final errors at the last tick, m)\n")
    print("| noise | emitter | with the others | alone | ratio of means | paired diff (with − alone) |"
          " agents, three emitters | agents, one-emitter study | paired diff |")
    print("|---|---|---|---|---|---|---|---|---|")
    for l in levels:
        a3 = [agent3[(l, s)] for s in seeds]
        a1 = [agent1[(l, s)] for s in seeds]
        for e in range(len(ids)):
            w = [final3[(l, s, e)] for s in seeds]
            o = [solo[(l, s, e)] for s in seeds]
            (mw, sw), (mo, so) = mean_se(w), mean_se(o)
            dm, ds = mean_se([x - y for x, y in zip(w, o)])
            agents = ""
            if e == 0:
                (m3, s3), (m1, s1) = mean_se(a3), mean_se(a1)
                am, asd = mean_se([x - y for x, y in zip(a3, a1)])
                agents = f" {m3:.3f} ± {s3:.3f} | {m1:.3f} ± {s1:.3f} | {am:+.3f} ± {asd:.3f} |"
            else:
                agents = " | | |"
            print(f"| {l:g} | {ids[e]} | {mw:.3f} ± {sw:.3f} | {mo:.3f} ± {so:.3f} | {mw / mo:.2f} |"
                  f" {dm:+.3f} ± {ds:.3f} |{agents}")

    # --- the moving emitter ---
    static_toml = out / "moving-assumed-static.toml"
    static_toml.write_text((SCEN / "moving-emitter.toml").read_text().replace(
        "resample_ratio = 0.5", 'resample_ratio = 0.5\nemitter_motion = "static"'))
    mv = montecarlo(b, out / "mc-moving", SCEN / "moving-emitter.toml", a.trials, a.moving_levels, a.jobs)
    ms = montecarlo(b, out / "mc-moving-static", static_toml, a.trials, a.moving_levels, a.jobs)
    walk = {(float(r["noise"]), int(r["seed"])): r for r in read_csv(mv / "emitters.csv")}
    stat = {(float(r["noise"]), int(r["seed"])): r for r in read_csv(ms / "emitters.csv")}
    print(f"\n### One emitter on a random walk, 0.05 m/s ({len(seeds)} seeds, `proposed`; mean over the"
          " second half of the mission, m)\n")
    print("| noise | tracking error | its PCRB | error / PCRB | filter taking it for static | paired diff (walk − static) |")
    print("|---|---|---|---|---|---|")
    for l in [float(x) for x in a.moving_levels.split(",")]:
        err = [float(walk[(l, s)]["second_half_err_m"]) for s in seeds]
        bound = [float(walk[(l, s)]["second_half_pcrb_m"]) for s in seeds]
        st_err = [float(stat[(l, s)]["second_half_err_m"]) for s in seeds]
        (me, se), (mb, sb), (mst, sst) = mean_se(err), mean_se(bound), mean_se(st_err)
        dm, ds = mean_se([x - y for x, y in zip(err, st_err)])
        print(f"| {l:g} | {me:.3f} ± {se:.3f} | {mb:.3f} ± {sb:.3f} | {me / mb:.2f} | {mst:.3f} ± {sst:.3f} |"
              f" {dm:+.3f} ± {ds:.3f} |")


if __name__ == "__main__":
    main()
