#!/usr/bin/env python3
"""What the paper's kinematic model costs on a real airframe: on a scenario (by
default common/scenarios/jsbsim-c172.toml), per seed and method, the final target and
agent errors of the swarm with kinematic (simulated) agents (`swarmloc run`) and with
every agent a JSBSim vehicle in lockstep (`swarmloc launch` + `agent --shim mavlink` +
jsbsim_vehicle.py), at the motion-noise level --noise (a multiple of the scenario's
P0, for both the simulated agents' true motion and the filter's P). Prints a Markdown
table of the means and, from the JSBSim flights' traces, how far the airframe's
ticks are from the kinematic model (per tick: the step length against V dt, and the
turn of the step against (g/V) tan(u) dt with u the reported bank); writes per-trial
rows to --csv.

  model_cost.py --swarmloc target/release/swarmloc --trials 20 --noise 0.1
(the binary built with --features mavlink; run with the venv's python, which has
jsbsim and pymavlink)
"""

import argparse
import csv
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def final(summary_path):
    with open(summary_path) as f:
        m = json.load(f)["methods"][0]
    return m["final_target_err_m"], m["final_agent_err_m"]


def noise_args(args):
    return [] if args.noise is None else ["--noise", str(args.noise)]


def kinematic(args, seed, method, out):
    subprocess.run([args.swarmloc, "run", "--scenario", args.scenario, "--seed", str(seed), "--method", method,
                    "--out", out] + noise_args(args), check=True, stdout=subprocess.DEVNULL)
    return final(os.path.join(out, "summary.json"))


def wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def deviations(trace_path, n_agents, speed, g, dt):
    """Per agent and tick t >= 2 of a JSBSim flight's trace: (step length - V dt, turn
    from step t - 1 to step t - (g/V) tan(u_{t-1}) dt), from the true positions and
    the reported bank: what the filter's motion model [eq:motion] gets wrong (it moves
    along the heading of the tick before, then turns by the tick's bank)."""
    with open(trace_path) as f:
        rows = list(csv.DictReader(f))
    out = []
    for i in range(n_agents):
        p = [(float(r[f"true_x_{i}"]), float(r[f"true_y_{i}"])) for r in rows]
        u = [float(r[f"u_{i}"]) for r in rows]
        for t in range(2, len(p)):
            d0 = (p[t - 1][0] - p[t - 2][0], p[t - 1][1] - p[t - 2][1])
            d1 = (p[t][0] - p[t - 1][0], p[t][1] - p[t - 1][1])
            if any(math.isnan(v) for v in d0 + d1 + (u[t - 1],)):
                continue
            turn = wrap(math.atan2(d1[1], d1[0]) - math.atan2(d0[1], d0[0]))
            out.append((math.hypot(*d1) - speed * dt, turn - g / speed * math.tan(u[t - 1]) * dt))
    return out


def jsbsim(args, seed, method, out, tag):
    n = args.agents
    run_id = f"cost-{os.getpid()}-{tag}"
    launch = [args.swarmloc, "launch", "--scenario", args.scenario, "--seed", str(seed), "--method", method,
              "--out", out, "--run-id", run_id, "--join-timeout-s", "60"] + noise_args(args)
    for i in range(n):
        launch += ["--external-agent", str(i)]
    procs = []
    lp = subprocess.Popen(launch, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    time.sleep(0.5)
    try:
        for i in range(n):
            port = free_port()
            procs.append(subprocess.Popen(
                [sys.executable, os.path.join(HERE, "jsbsim_vehicle.py"), "--scenario", args.scenario,
                 "--agent", str(i), "--seed", str(seed), "--mavlink", f"udpout:127.0.0.1:{port}",
                 "--clock", "lockstep", "--exit-after-s", "600"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            procs.append(subprocess.Popen(
                [args.swarmloc, "agent", "--id", str(i), "--shim", "mavlink", "--mavlink",
                 f"udpin:127.0.0.1:{port}", "--mavlink-lockstep", "--run-id", run_id, "--scenario", args.scenario,
                 "--seed", str(seed), "--method", method] + noise_args(args),
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _, err = lp.communicate(timeout=600)
        if lp.returncode != 0:
            raise RuntimeError(f"launch failed: {err.decode()}")
    finally:
        for p in procs:
            p.kill()
            p.wait()
    return final(os.path.join(out, "summary.json"))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swarmloc", required=True)
    ap.add_argument("--scenario", default=os.path.join(ROOT, "common/scenarios/jsbsim-c172.toml"))
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--agents", type=int, default=4, help="how many agents are JSBSim vehicles (0..n-1)")
    ap.add_argument("--methods", default="proposed,pf-only")
    ap.add_argument("--csv", default="model_cost.csv")
    ap.add_argument("--noise", type=float, help="the motion-noise level (default: the scenario's)")
    args = ap.parse_args()
    with open(args.scenario, "rb") as f:
        import tomllib
        sc = tomllib.load(f)
    m = sc["motion"]
    speed, g, dt = float(m["speed_mps"]), float(m["gravity_mps2"]), float(m["dt_s"])
    p0 = sc["noise"]["p0_sigma"]
    level = float(sc["noise"]["level"]) if args.noise is None else args.noise
    rows = []
    devs = []
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods.split(","):
            for seed in range(args.trials):
                k = kinematic(args, seed, method, os.path.join(tmp, f"k-{method}-{seed}"))
                jdir = os.path.join(tmp, f"j-{method}-{seed}")
                j = jsbsim(args, seed, method, jdir, f"{method}-{seed}")
                devs += deviations(os.path.join(jdir, "trace.csv"), args.agents, speed, g, dt)
                rows.append((method, seed, *k, *j))
                print(f"{method} seed {seed}: kinematic {k[0]:.1f} / {k[1]:.1f} m, JSBSim {j[0]:.1f} / {j[1]:.1f} m",
                      file=sys.stderr, flush=True)
    with open(args.csv, "w") as f:
        f.write("method,seed,kin_target_m,kin_agent_m,jsbsim_target_m,jsbsim_agent_m\n")
        for r in rows:
            f.write(",".join(str(v) for v in r) + "\n")
    print("| method | agents | trials | final target error (m) | final agent error (m) |")
    print("|---|---|---:|---:|---:|")
    for method in args.methods.split(","):
        rs = [r for r in rows if r[0] == method]
        for name, ti, ai in (("kinematic", 2, 3), ("JSBSim c172x", 4, 5)):
            t = [r[ti] for r in rs]
            a = [r[ai] for r in rs]
            print(f"| {method} | {name} | {len(rs)} | {statistics.mean(t):.1f} ± {statistics.stdev(t) / len(t) ** 0.5:.1f} "
                  f"| {statistics.mean(a):.1f} ± {statistics.stdev(a) / len(a) ** 0.5:.1f} |")
    if devs:
        rms = lambda v: math.sqrt(sum(x * x for x in v) / len(v))  # noqa: E731
        dl, dpsi = [d[0] for d in devs], [d[1] for d in devs]
        print(f"\nmotion noise level {level}: the simulated agents' and the filter's sigma per tick "
              f"{math.sqrt(level) * p0[0]:.2f} m, {math.sqrt(level) * p0[2]:.4f} rad")
        print(f"the JSBSim airframe against the kinematic model, {len(devs)} ticks: step length "
              f"{statistics.mean(dl):+.2f} m mean, {rms(dl):.2f} m rms; turn of the step "
              f"{statistics.mean(dpsi):+.4f} rad mean, {rms(dpsi):.4f} rad rms "
              f"(max |.| {max(abs(x) for x in dpsi):.4f})")


if __name__ == "__main__":
    main()
