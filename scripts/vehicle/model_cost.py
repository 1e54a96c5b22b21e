#!/usr/bin/env python3
"""What the paper's kinematic model costs on a real airframe: on a scenario (by
default common/scenarios/jsbsim-c172.toml), per seed and method, the final target and
agent errors of the swarm with kinematic (simulated) agents (`swarmloc run`) and with
every agent a JSBSim vehicle in lockstep (`swarmloc launch` + `agent --shim mavlink` +
jsbsim_vehicle.py). Prints a Markdown table of the means; writes per-trial rows to
--csv.

  model_cost.py --swarmloc target/release/swarmloc --trials 20
(the binary built with --features mavlink; run with the venv's python, which has
jsbsim and pymavlink)
"""

import argparse
import json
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


def kinematic(args, seed, method, out):
    subprocess.run([args.swarmloc, "run", "--scenario", args.scenario, "--seed", str(seed), "--method", method,
                    "--out", out], check=True, stdout=subprocess.DEVNULL)
    return final(os.path.join(out, "summary.json"))


def jsbsim(args, seed, method, out, tag):
    n = args.agents
    run_id = f"cost-{os.getpid()}-{tag}"
    launch = [args.swarmloc, "launch", "--scenario", args.scenario, "--seed", str(seed), "--method", method,
              "--out", out, "--run-id", run_id, "--join-timeout-s", "60"]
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
                 "--seed", str(seed), "--method", method],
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
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods.split(","):
            for seed in range(args.trials):
                k = kinematic(args, seed, method, os.path.join(tmp, f"k-{method}-{seed}"))
                j = jsbsim(args, seed, method, os.path.join(tmp, f"j-{method}-{seed}"), f"{method}-{seed}")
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


if __name__ == "__main__":
    main()
