//! `scripts/slurm/montecarlo.sbatch` on a real one-node Slurm: the test starts its own
//! munged, slurmctld and slurmd (no systemd; a private key, socket, ports and
//! configuration in a temporary directory, nothing in /etc touched), submits the
//! array of 3 shards and the merge job with `--dependency=afterok`, checks the merged
//! study against the unsharded one byte for byte, and stops what it started.
//!
//! Needs root and Debian's `slurm-wlm` and `munge` (`.ci/run` installs them), so it is
//! ignored by default and CI runs it with `--include-ignored`; run without root it fails.

use crate::shard::assert_same_study;
use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The whole test's deadline: past it, the cluster is torn down and the test fails.
const DEADLINE: Duration = Duration::from_secs(240);

const STUDY: [&str; 8] = [
    "--noise",
    "0,2",
    "--particles",
    "60",
    "--ticks",
    "20",
    "--methods",
    "pf-only,proposed,lookahead",
];

/// The daemons this test started, stopped (by their pid files) when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    jobs: Vec<String>,
}

impl Cluster {
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    fn pid(&self, name: &str) -> Option<String> {
        std::fs::read_to_string(self.dir.join(name))
            .ok()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if !self.jobs.is_empty() {
            let _ = self.cmd("scancel").args(&self.jobs).status();
        }
        for name in ["slurmd.pid", "slurmctld.pid", "munge/munged.pid"] {
            let Some(pid) = self.pid(name) else { continue };
            let _ = Command::new("kill").args(["-TERM", &pid]).status();
            let gone = Instant::now() + Duration::from_secs(10);
            while Path::new(&format!("/proc/{pid}")).exists() && Instant::now() < gone {
                // A zombie of ours is gone too: its /proc entry has state Z.
                if std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .is_ok_and(|s| s.split_whitespace().nth(2) == Some("Z"))
                {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = Command::new("kill").args(["-KILL", &pid]).status();
        }
    }
}

fn run(c: &mut Command, what: &str) -> String {
    let out = c.output().unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        out.status.success(),
        "{what} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn start_cluster(dir: &Path) -> Cluster {
    let munge = dir.join("munge");
    std::fs::create_dir_all(&munge).unwrap();
    for d in ["state", "spool"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&munge, std::fs::Permissions::from_mode(0o700)).unwrap();
    let key = munge.join("munge.key");
    let mut bytes = vec![0u8; 1024];
    std::io::Read::read_exact(&mut std::fs::File::open("/dev/urandom").unwrap(), &mut bytes).unwrap();
    std::fs::write(&key, &bytes).unwrap();
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o400)).unwrap();
    let host = run(Command::new("hostname").arg("-s"), "hostname -s");
    let conf = dir.join("slurm.conf");
    let d = dir.display();
    let (ctld_port, d_port) = (free_port(), free_port());
    std::fs::write(
        &conf,
        format!(
            "ClusterName=swarmloc-test\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld_port}\n\
             SlurmdPort={d_port}\n\
             SlurmUser=root\n\
             SlurmdUser=root\n\
             AuthType=auth/munge\n\
             AuthInfo=socket={d}/munge/munged.socket\n\
             CredType=cred/munge\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             SchedulerType=sched/backfill\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_Core\n\
             ReturnToService=2\n\
             StateSaveLocation={d}/state\n\
             SlurmdSpoolDir={d}/spool\n\
             SlurmctldPidFile={d}/slurmctld.pid\n\
             SlurmdPidFile={d}/slurmd.pid\n\
             SlurmctldLogFile={d}/slurmctld.log\n\
             SlurmdLogFile={d}/slurmd.log\n\
             JobAcctGatherType=jobacct_gather/none\n\
             MpiDefault=none\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs=2 State=UNKNOWN\n\
             PartitionName=debug Nodes={host} Default=YES MaxTime=INFINITE State=UP\n"
        ),
    )
    .unwrap();
    let cluster = Cluster {
        dir: dir.to_path_buf(),
        conf,
        jobs: Vec::new(),
    };
    // munged refuses root without --force; its socket and key are this test's own.
    run(
        Command::new("munged")
            .arg("--force")
            .arg(format!("--socket={}", munge.join("munged.socket").display()))
            .arg(format!("--key-file={}", key.display()))
            .arg(format!("--pid-file={}", munge.join("munged.pid").display()))
            .arg(format!("--log-file={}", munge.join("munged.log").display()))
            .arg(format!("--seed-file={}", munge.join("munged.seed").display())),
        "munged",
    );
    run(&mut cluster.cmd("slurmctld"), "slurmctld");
    run(cluster.cmd("slurmd").args(["-N", &host]), "slurmd");
    cluster
}

fn wait_for(deadline: Instant, what: &str, cluster: &Cluster, mut done: impl FnMut() -> bool) {
    while !done() {
        if Instant::now() > deadline {
            let log = |n: &str| std::fs::read_to_string(cluster.dir.join(n)).unwrap_or_default();
            let tail = |s: String| s.lines().rev().take(15).collect::<Vec<_>>().join("\n");
            panic!(
                "{what}: not within the test's deadline\nslurmctld.log (last lines, newest first):\n{}\nslurmd.log:\n{}",
                tail(log("slurmctld.log")),
                tail(log("slurmd.log"))
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn is_root() -> bool {
    run(Command::new("id").arg("-u"), "id -u") == "0"
}

#[test]
#[ignore = "needs root, slurm-wlm and munge: starts munged, slurmctld and slurmd (CI runs it with --include-ignored)"]
fn a_slurm_job_array_and_its_merge_equal_the_unsharded_study() {
    assert!(
        is_root(),
        "this test starts Slurm's daemons and needs root (CI runs as root)"
    );
    for tool in ["munged", "slurmctld", "slurmd", "sbatch", "sinfo", "scontrol"] {
        assert!(
            Command::new("sh")
                .args(["-c", &format!("command -v {tool}")])
                .output()
                .is_ok_and(|o| o.status.success()),
            "{tool} is missing: apt-get install slurm-wlm munge (.ci/run does)"
        );
    }
    let deadline = Instant::now() + DEADLINE;
    let d = tempdir();
    let mut cluster = start_cluster(d.path());
    wait_for(deadline, "the node to be idle", &cluster, || {
        cluster
            .cmd("sinfo")
            .args(["-h", "-o", "%T"])
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
    });

    let full = d.path().join("full");
    let mut a = vec!["montecarlo", "--trials", "7"];
    a.extend_from_slice(&STUDY);
    let full_s = full.display().to_string();
    a.extend_from_slice(&["--out", &full_s]);
    swarmloc_ok(&a);

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm/montecarlo.sbatch");
    let study = d.path().join("study");
    let out_pattern = d.path().join("slurm-%A_%a.out");
    let array = run(
        cluster
            .cmd("sbatch")
            .env("SWARMLOC", env!("CARGO_BIN_EXE_swarmloc"))
            .args(["--parsable", "--array=0-2", "-D"])
            .arg(d.path())
            .arg("-o")
            .arg(&out_pattern)
            .arg(&script)
            .args(["shard"])
            .arg(&study)
            .args(["3", "7"])
            .args(STUDY),
        "sbatch of the array",
    );
    cluster.jobs.push(array.clone());
    let merge_out = d.path().join("merge.out");
    let merge = run(
        cluster
            .cmd("sbatch")
            .env("SWARMLOC", env!("CARGO_BIN_EXE_swarmloc"))
            .arg("--parsable")
            .arg(format!("--dependency=afterok:{array}"))
            .arg("-D")
            .arg(d.path())
            .arg("-o")
            .arg(&merge_out)
            .arg(&script)
            .arg("merge")
            .arg(&study)
            .arg("3"),
        "sbatch of the merge",
    );
    cluster.jobs.push(merge.clone());
    let state = |job: &str| {
        let out = cluster
            .cmd("scontrol")
            .args(["show", "job", job])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default();
        out.split_whitespace()
            .find_map(|w| w.strip_prefix("JobState=").map(str::to_string))
            .unwrap_or_default()
    };
    wait_for(deadline, "the merge job to end", &cluster, || {
        matches!(
            state(&merge).as_str(),
            "COMPLETED" | "FAILED" | "CANCELLED" | "TIMEOUT" | "NODE_FAIL" | "OUT_OF_MEMORY"
        )
    });
    let merged_state = state(&merge);
    let logs = || {
        let mut s = String::new();
        for i in 0..3 {
            let p = d.path().join(format!("slurm-{array}_{i}.out"));
            s.push_str(&format!(
                "--- {}\n{}",
                p.display(),
                std::fs::read_to_string(&p).unwrap_or_default()
            ));
        }
        s.push_str(&format!(
            "--- merge\n{}",
            std::fs::read_to_string(&merge_out).unwrap_or_default()
        ));
        s
    };
    assert_eq!(merged_state, "COMPLETED", "{}", logs());
    // Each array task ran its own shard.
    for i in 0..3 {
        let m: serde_json::Value =
            serde_json::from_str(&read(&study.join(format!("shard-{i}/manifest.json")))).unwrap();
        assert_eq!(m["shard_index"], i, "{}", logs());
        assert_eq!(m["identity"]["shard_count"], 3);
    }
    assert_same_study(&full, &study.join("merged"));
    cluster.jobs.clear();
    drop(cluster);
}
