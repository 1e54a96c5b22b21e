//! `scripts/slurm/montecarlo.sbatch` on a real one-node Slurm: the test starts its own
//! munged, slurmctld and slurmd (no systemd; a private key, socket, ports and
//! configuration in a temporary directory, nothing in /etc touched), submits the
//! array of 3 shards and the merge job with `--dependency=afterok`, checks the merged
//! study against the unsharded one byte for byte, and stops what it started, leaving
//! no process behind, not even a zombie.
//!
//! Needs root and Debian's `slurm-wlm` and `munge` (`.ci/run` installs them), so it is
//! ignored by default and CI runs it with `--include-ignored`; run without root it fails.

use crate::util::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The whole test's deadline: past it, the cluster is torn down and the test fails.
const DEADLINE: Duration = Duration::from_secs(240);

/// The daemons run in a PID namespace of their own (`unshare --pid --fork
/// --mount-proc`) whose first process, this shell, starts them and then only waits.
/// The daemons fork into the background and slurmd double-forks each slurmstepd, so
/// they end up orphans: outside a namespace their parent is the machine's init, which
/// in a container may never reap them (this test used to leave munged, slurmctld,
/// slurmd and slurmstepd zombies behind). In the namespace the shell is their init and
/// reaps them (bash waits for any child), and when it ends the kernel kills and reaps
/// whatever is left inside; `unshare`, the test's own child, is waited for.
/// Arguments: the munge directory, the host name, the test directory.
const CLUSTER_SH: &str = r#"set -eu
trap 'exit 0' TERM
munged --force --socket="$1/munged.socket" --key-file="$1/munge.key" \
    --pid-file="$1/munged.pid" --log-file="$1/munged.log" --seed-file="$1/munged.seed"
slurmctld
slurmd -N "$2"
touch "$3/started"
while :; do sleep 1; done
"#;

/// The cluster this test started, torn down when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    jobs: Vec<String>,
    /// `unshare`, the parent of the namespace's first process.
    ns: Child,
}

impl Cluster {
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(name)).unwrap_or_default()
    }

    /// The namespace's first process (the shell), by its pid outside: `unshare`'s
    /// only child.
    fn init_pid(&self) -> Option<u32> {
        let id = self.ns.id();
        std::fs::read_to_string(format!("/proc/{id}/task/{id}/children"))
            .ok()?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    }

    /// Every process in the namespace now, as (pid outside, start time, name).
    fn processes(&self) -> Vec<(u32, String, String)> {
        let ns = |pid: &str, link: &str| std::fs::read_link(format!("/proc/{pid}/ns/{link}")).ok();
        let Some(inside) = ns(&self.ns.id().to_string(), "pid_for_children") else {
            return Vec::new();
        };
        let mut found = Vec::new();
        for e in std::fs::read_dir("/proc").unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Ok(pid) = name.parse::<u32>() else { continue };
            if ns(&name, "pid").as_ref() != Some(&inside) {
                continue;
            }
            if let Some((comm, start)) = proc_stat(pid) {
                found.push((pid, start, comm));
            }
        }
        found
    }
}

/// (name, start time) of a process from `/proc/PID/stat`, while it has an entry there
/// (a zombie has one too).
fn proc_stat(pid: u32) -> Option<(String, String)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // pid (comm) state ppid …: the name may hold spaces, the fields after it do not.
    let (head, rest) = stat.rsplit_once(')')?;
    let comm = head.split_once('(')?.1.to_string();
    // starttime is field 22; `rest` starts at field 3.
    let start = rest.split_whitespace().nth(19)?.to_string();
    Some((comm, start))
}

/// The state letter of a process (Z for a zombie), while it has an entry.
fn proc_state(pid: u32) -> Option<String> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some(stat.rsplit_once(')')?.1.split_whitespace().next()?.to_string())
}

impl Drop for Cluster {
    fn drop(&mut self) {
        if !self.jobs.is_empty() {
            let _ = self.cmd("scancel").args(&self.jobs).status();
        }
        // End the shell (TERM, then KILL), never `unshare` first: the shell would
        // become an orphan of the machine's init, unreaped.
        let signal = |sig: &str, pid: Option<u32>| {
            if let Some(pid) = pid {
                let _ = Command::new("kill").args([sig, &pid.to_string()]).status();
            }
        };
        signal("-TERM", self.init_pid());
        let gone = Instant::now() + Duration::from_secs(10);
        while self.ns.try_wait().ok().flatten().is_none() && Instant::now() < gone {
            std::thread::sleep(Duration::from_millis(50));
        }
        if self.ns.try_wait().ok().flatten().is_none() {
            signal("-KILL", self.init_pid());
            let gone = Instant::now() + Duration::from_secs(10);
            while self.ns.try_wait().ok().flatten().is_none() && Instant::now() < gone {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        let _ = self.ns.kill();
        let _ = self.ns.wait();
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
    let log = std::fs::File::create(dir.join("cluster.log")).unwrap();
    let ns = Command::new("unshare")
        .args([
            "--pid",
            "--fork",
            "--mount-proc",
            "--kill-child",
            "bash",
            "-c",
            CLUSTER_SH,
            "cluster",
        ])
        .arg(&munge)
        .arg(&host)
        .arg(dir)
        .env("SLURM_CONF", &conf)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("unshare: cannot start: {e}"));
    Cluster {
        dir: dir.to_path_buf(),
        conf,
        jobs: Vec::new(),
        ns,
    }
}

fn wait_for(deadline: Instant, what: &str, cluster: &mut Cluster, mut done: impl FnMut(&Cluster) -> bool) {
    while !done(cluster) {
        let ended = cluster.ns.try_wait().ok().flatten();
        if Instant::now() > deadline || ended.is_some() {
            let tail = |s: String| s.lines().rev().take(15).collect::<Vec<_>>().join("\n");
            let why = match ended {
                Some(status) => format!("the cluster's namespace ended ({status})"),
                None => "not within the test's deadline".to_string(),
            };
            panic!(
                "{what}: {why}\ncluster.log:\n{}\nslurmctld.log (last lines, newest first):\n{}\nslurmd.log:\n{}",
                cluster.log("cluster.log"),
                tail(cluster.log("slurmctld.log")),
                tail(cluster.log("slurmd.log"))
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
    wait_for(deadline, "the node to be idle", &mut cluster, |cluster| {
        cluster
            .cmd("sinfo")
            .args(["-h", "-o", "%T"])
            .output()
            .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "idle")
    });

    let full = d.path().join("full");
    study_into(&study_args(SMALL_STUDY_TRIALS, &SMALL_STUDY, &[]), &full);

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
            .args(["3", SMALL_STUDY_TRIALS])
            .args(SMALL_STUDY),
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
    let state = |cluster: &Cluster, job: &str| {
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
    wait_for(deadline, "the merge job to end", &mut cluster, |cluster| {
        matches!(
            state(cluster, &merge).as_str(),
            "COMPLETED" | "FAILED" | "CANCELLED" | "TIMEOUT" | "NODE_FAIL" | "OUT_OF_MEMORY"
        )
    });
    let merged_state = state(&cluster, &merge);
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

    // The daemons ran in the cluster's namespace, and once it is torn down none of its
    // processes is left, not even as a zombie.
    let inside = cluster.processes();
    let names: Vec<&str> = inside.iter().map(|(_, _, n)| n.as_str()).collect();
    for daemon in ["munged", "slurmctld", "slurmd"] {
        assert!(
            names.contains(&daemon),
            "{daemon} is not in the cluster's namespace: {names:?}"
        );
    }
    drop(cluster);
    let left: Vec<String> = inside
        .iter()
        .filter(|(pid, start, _)| proc_stat(*pid).is_some_and(|(_, s)| s == *start))
        .map(|(pid, _, name)| format!("{name} ({pid}, state {})", proc_state(*pid).unwrap_or_default()))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
