//! Issue 15: agents on other hosts over Zenoh, tested as two hosts on one machine: two
//! network namespaces joined by a veth pair, the ground station (`launch`) in one, the
//! remote agent in the other with a private `/dev/shm` (`unshare --mount` and a
//! tmpfs), so nothing can pass through shared memory. The link uses the documented
//! example configuration (`docs/examples/zenoh/`: TLS and user/password), with
//! certificates made here by `openssl`.
//!
//! The namespace tests need root, `ip netns`, `unshare` and `openssl`: they are
//! `#[ignore]`d with that reason, `.ci/run` (as root, after installing what a fresh
//! machine lacks) runs them with `--include-ignored`, and run without what they need
//! they fail saying so. The tests on loopback run everywhere.

use crate::launch::{iceoryx2_files, run_trace};
use crate::util::*;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_swarmloc");

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&read(&dir.join("summary.json"))).unwrap()
}

fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|st| {
        st.lines()
            .find_map(|l| l.strip_prefix("Uid:"))
            .is_some_and(|u| u.split_whitespace().nth(1) == Some("0"))
    })
}

fn have(tool: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {tool} >/dev/null")])
        .status()
        .is_ok_and(|s| s.success())
}

fn run_ok(cmd: &str, args: &[&str]) {
    let out = Command::new(cmd).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{cmd} {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Distinct namespaces, links and subnets for the tests of this process.
static NEXT: AtomicUsize = AtomicUsize::new(0);

/// Two "hosts" on this machine; removing them (also when a test fails) kills every
/// process left in them and deletes the namespaces, which removes the veth pair.
struct Hosts {
    ground: String,
    remote: String,
    /// The remote end of the veth pair (in `remote`).
    remote_link: String,
    ground_ip: String,
    /// A third host, when a test asks for one ([`Hosts::add_third`]): its namespace
    /// and address.
    third: Option<(String, String)>,
}

impl Hosts {
    /// The two hosts; a test that needs them fails where this machine cannot make them.
    fn new() -> Self {
        assert!(
            is_root(),
            "needs root for `ip netns` (run as root, or leave out `--include-ignored`)"
        );
        assert!(
            have("ip") && have("unshare") && have("openssl"),
            "needs ip (iproute2), unshare (util-linux) and openssl (`.ci/run` installs them)"
        );
        let k = NEXT.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}{k}", std::process::id());
        let net = format!("10.{}.{}", 150 + k, std::process::id() % 250);
        let h = Hosts {
            ground: format!("swlg{tag}"),
            remote: format!("swlr{tag}"),
            remote_link: format!("swr{tag}"),
            ground_ip: format!("{net}.1"),
            third: None,
        };
        let ground_link = format!("swg{tag}");
        for ns in [&h.ground, &h.remote] {
            run_ok("ip", &["netns", "add", ns]);
        }
        run_ok(
            "ip",
            &[
                "link",
                "add",
                &ground_link,
                "type",
                "veth",
                "peer",
                "name",
                &h.remote_link,
            ],
        );
        run_ok("ip", &["link", "set", &ground_link, "netns", &h.ground]);
        run_ok("ip", &["link", "set", &h.remote_link, "netns", &h.remote]);
        for (ns, dev, ip) in [
            (&h.ground, &ground_link, format!("{net}.1/24")),
            (&h.remote, &h.remote_link, format!("{net}.2/24")),
        ] {
            run_ok("ip", &["-n", ns, "addr", "add", &ip, "dev", dev]);
            run_ok("ip", &["-n", ns, "link", "set", dev, "up"]);
            run_ok("ip", &["-n", ns, "link", "set", "lo", "up"]);
        }
        h
    }

    fn pids(&self, ns: &str) -> Vec<u32> {
        let out = Command::new("ip").args(["netns", "pids", ns]).output().unwrap();
        String::from_utf8_lossy(&out.stdout)
            .split_whitespace()
            .filter_map(|p| p.parse().ok())
            .collect()
    }

    /// The endpoint the ground station listens on.
    fn endpoint(&self, port: u16) -> String {
        format!("tls/{}:{port}", self.ground_ip)
    }

    /// `swarmloc launch …` on the ground host.
    fn launch(&self, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ground, BIN, "launch"]).args(args);
        c
    }

    /// `swarmloc agent …` on the remote host, with a private /dev/shm whose content is
    /// listed into `shm_list` when the agent has ended.
    fn agent(&self, shm_list: &Path, args: &[&str]) -> Command {
        Self::agent_on(&self.remote, shm_list, args)
    }

    /// A third host (issue 45): its own namespace and address, on a veth pair of its
    /// own to the ground host, with a route to the ground station's address over it.
    /// Returns its address.
    fn add_third(&mut self) -> String {
        let k = NEXT.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}{k}", std::process::id());
        let net = format!("10.{}.{}", 150 + k, std::process::id() % 250);
        let (ns, on_ground, on_third) = (format!("swlx{tag}"), format!("swgx{tag}"), format!("swx{tag}"));
        run_ok("ip", &["netns", "add", &ns]);
        self.third = Some((ns.clone(), format!("{net}.2")));
        run_ok(
            "ip",
            &[
                "link", "add", &on_ground, "type", "veth", "peer", "name", &on_third,
            ],
        );
        run_ok("ip", &["link", "set", &on_ground, "netns", &self.ground]);
        run_ok("ip", &["link", "set", &on_third, "netns", &ns]);
        for (n, dev, ip) in [
            (&self.ground, &on_ground, format!("{net}.1/24")),
            (&ns, &on_third, format!("{net}.2/24")),
        ] {
            run_ok("ip", &["-n", n, "addr", "add", &ip, "dev", dev]);
            run_ok("ip", &["-n", n, "link", "set", dev, "up"]);
            run_ok("ip", &["-n", n, "link", "set", "lo", "up"]);
        }
        run_ok(
            "ip",
            &[
                "-n",
                &ns,
                "route",
                "add",
                &format!("{}/32", self.ground_ip),
                "dev",
                &on_third,
            ],
        );
        format!("{net}.2")
    }

    /// `swarmloc agent …` on the third host, as [`Hosts::agent`].
    fn third_agent(&self, shm_list: &Path, args: &[&str]) -> Command {
        Self::agent_on(&self.third.as_ref().expect("a third host").0, shm_list, args)
    }

    fn agent_on(ns: &str, shm_list: &Path, args: &[&str]) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns, "unshare", "--mount", "sh", "-c"])
            .arg(
                "mount -t tmpfs swl-remote-shm /dev/shm || exit 97; \"$@\"; rc=$?; \
                 ls -A /dev/shm > \"$SHM_LIST\"; exit $rc",
            )
            .args(["sh", BIN, "agent"])
            .args(args)
            .env("SHM_LIST", shm_list);
        c
    }

    /// The pid of the swarmloc process on the remote host.
    fn remote_agent_pid(&self) -> Option<u32> {
        self.pids(&self.remote).into_iter().find(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm")).is_ok_and(|c| c.trim() == "swarmloc")
        })
    }

    fn set_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        run_ok(
            "ip",
            &["-n", &self.remote, "link", "set", &self.remote_link, state],
        );
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        let third = self.third.as_ref().map(|t| &t.0);
        for ns in [&self.ground, &self.remote].into_iter().chain(third) {
            for p in self.pids(ns) {
                let _ = Command::new("kill").args(["-KILL", &p.to_string()]).status();
            }
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// What a two-host test run needs: its output directory, the TLS configurations for
/// a password (in their own directory, which the tests also use for scratch files),
/// a run id and the ground station's endpoint.
struct Secured {
    out: tempfile::TempDir,
    cfg: tempfile::TempDir,
    /// (run id, endpoint, output dir, ground config, remote config) as arguments.
    args: (String, String, String, String, String),
}

impl Hosts {
    /// The run `tag` on `port`, the remote side configured with `password`.
    fn secured(&self, tag: &str, port: u16, password: &str) -> Secured {
        let (out, cfg) = (tempdir(), tempdir());
        let (ground_cfg, remote_cfg) = secured_configs(cfg.path(), &self.ground_ip, password);
        let args = (
            format!("{tag}-{}", std::process::id()),
            self.endpoint(port),
            s(out.path()),
            s(&ground_cfg),
            s(&remote_cfg),
        );
        Secured { out, cfg, args }
    }
}

/// The example configuration of `docs/examples/zenoh/` with certificates made here
/// for the ground station's address: (ground config, remote config).
fn secured_configs(dir: &Path, ground_ip: &str, password: &str) -> (PathBuf, PathBuf) {
    let p = |f: &str| s(&dir.join(f));
    let sh = format!(
        "set -e; cd {d}; \
         openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 1 \
           -subj /CN=swarmloc-test-ca -keyout ca.key -out ca.pem 2>/dev/null; \
         openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
           -subj /CN=ground -keyout ground.key -out ground.csr 2>/dev/null; \
         printf 'subjectAltName=IP:{ground_ip}\\n' > san.ext; \
         openssl x509 -req -in ground.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 1 \
           -extfile san.ext -out ground.pem 2>/dev/null",
        d = s(dir)
    );
    run_ok("sh", &["-c", &sh]);
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/examples/zenoh");
    let fix = |name: &str, subs: &[(&str, String)]| -> PathBuf {
        let mut text = read(&examples.join(name));
        for (from, to) in subs {
            assert!(text.contains(from), "{name} has no {from:?}");
            text = text.replace(from, to);
        }
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let users = read(&examples.join("users.txt"));
    std::fs::write(dir.join("users.txt"), users).unwrap();
    let lease = ("lease: 2000", "lease: 1000".to_string());
    let ground = fix(
        "ground.json5",
        &[
            ("\"ground.pem\"", format!("{:?}", p("ground.pem"))),
            ("\"ground.key\"", format!("{:?}", p("ground.key"))),
            ("\"users.txt\"", format!("{:?}", p("users.txt"))),
            lease.clone(),
        ],
    );
    let remote = fix(
        "remote.json5",
        &[
            ("\"ca.pem\"", format!("{:?}", p("ca.pem"))),
            ("\"change-me\"", format!("{password:?}")),
            lease,
        ],
    );
    (ground, remote)
}

/// A child's stderr, collected as it comes by a thread of its own.
struct Collected {
    text: Arc<Mutex<String>>,
    /// Set by that thread once the pipe reached its end (every writer closed it).
    done: Arc<std::sync::atomic::AtomicBool>,
}

impl Collected {
    fn of(child: &mut Child) -> Self {
        let text = Arc::new(Mutex::new(String::new()));
        let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (t, d) = (Arc::clone(&text), Arc::clone(&done));
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let mut g = t.lock().unwrap();
                g.push_str(&line);
                g.push('\n');
            }
            d.store(true, Ordering::SeqCst);
        });
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || std::io::copy(&mut BufReader::new(out), &mut std::io::sink()));
        }
        Collected { text, done }
    }

    /// What came so far (the child may still be writing).
    fn text(&self) -> String {
        self.text.lock().unwrap().clone()
    }

    /// Everything the child wrote, for a child that has ended: waits until the
    /// reading thread has reached the end of the pipe (at most 20 s, in case a
    /// process the child left behind still holds it), so nothing the child wrote last
    /// is missing. Reading [`Self::text`] right after `wait()` raced that thread.
    fn all(&self) -> String {
        let start = Instant::now();
        while !self.done.load(Ordering::SeqCst) && start.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.text()
    }

    /// Waits until `what` appears `times` times (a guard against a hang, not a
    /// timing assertion).
    fn wait_for(&self, what: &str, times: usize, child: &mut Child) {
        let start = Instant::now();
        while self.text().matches(what).count() < times {
            if let Some(st) = child.try_wait().unwrap() {
                panic!("ended ({st}) before {what:?} x{times}:\n{}", self.all());
            }
            assert!(
                start.elapsed() < Duration::from_secs(90),
                "no {what:?} x{times}:\n{}",
                self.text()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// A ground station on this host: `launch` into `dir` with agent 2 remote, listening on
/// `ep`, with `extra` options; its stderr collected.
fn ground_station(dir: &str, run_id: &str, ep: &str, extra: &[&str]) -> (Child, Collected) {
    let mut c = Command::new(BIN);
    c.args([
        "launch",
        "--out",
        dir,
        "--run-id",
        run_id,
        "--remote-agent",
        "2",
        "--listen",
        ep,
    ])
    .args(extra);
    let mut child = piped(c);
    let err = Collected::of(&mut child);
    (child, err)
}

fn piped(mut c: Command) -> Child {
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

/// Under asap pace, a swarm with agent 2 in the other namespace, over TLS with a
/// password, writes the in-process trial's `trace.csv` byte for byte, and leaves no
/// process, namespace or shared-memory file behind; the remote host's /dev/shm stays
/// empty.
#[test]
#[ignore = "needs root: network namespaces (`ip netns`), `unshare`, `openssl`"]
fn a_remote_agent_in_another_namespace_flies_the_run_byte_for_byte() {
    let hosts = Hosts::new();
    let run = hosts.secured("zt", 7447, "change-me");
    let (l, cfg) = (&run.out, &run.cfg);
    let (run_id, ep, ld, gc, rc) = run.args.clone();
    let r = tempdir();
    let ran = run_trace(&[&["--method", "proposed"][..], &SMALL].concat(), r.path());
    let mut launch = hosts.launch(
        &[
            &["--out", &ld, "--run-id", &run_id, "--remote-agent", "2"][..],
            &["--listen", &ep, "--zenoh-config", &gc],
            &SMALL,
        ]
        .concat(),
    );
    let mut ground = piped({
        launch.stdin(Stdio::null());
        launch
    });
    let ground_err = Collected::of(&mut ground);
    let shm = cfg.path().join("remote-shm.txt");
    let mut agent = piped(
        hosts.agent(
            &shm,
            &[
                &[
                    "--id",
                    "2",
                    "--connect",
                    &ep,
                    "--zenoh-config",
                    &rc,
                    "--run-id",
                    &run_id,
                ][..],
                &SMALL,
            ]
            .concat(),
        ),
    );
    let agent_err = Collected::of(&mut agent);
    let st = ground.wait().unwrap();
    assert!(
        st.success(),
        "launch: {}\nagent: {}",
        ground_err.all(),
        agent_err.all()
    );
    assert!(agent.wait().unwrap().success(), "agent: {}", agent_err.all());

    assert!(
        read(&l.path().join("trace.csv")) == ran,
        "the remote swarm's trace differs from run's"
    );
    let sum = summary(l.path());
    assert_eq!(sum["swarm"]["remote_agents"], serde_json::json!([2]));
    assert_eq!(sum["swarm"]["lost_agents"], serde_json::json!([]));
    assert_eq!(read(&shm), "", "the remote host's /dev/shm");
    let lat: serde_json::Value = serde_json::from_str(&read(&l.path().join("latency.json"))).unwrap();
    assert!(
        lat["hops"]["remote_round_trip"]["count"].as_u64().unwrap() >= 19,
        "{}",
        lat["hops"]
    );
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    let (g, rm) = (hosts.ground.clone(), hosts.remote.clone());
    assert_eq!(
        hosts.pids(&g),
        Vec::<u32>::new(),
        "processes left on the ground host"
    );
    assert_eq!(
        hosts.pids(&rm),
        Vec::<u32>::new(),
        "processes left on the remote host"
    );
    drop(hosts);
    let list = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let list = String::from_utf8_lossy(&list.stdout);
    assert!(
        !list.contains(&g) && !list.contains(&rm),
        "namespaces left: {list}"
    );
}

/// Killing the remote agent, and taking its link down, each give today's lost-agent
/// semantics (one deadline, the swarm carries on, `summary.json` names it); a
/// restarted agent and a restored link rejoin.
#[test]
#[ignore = "needs root: network namespaces (`ip netns`), `unshare`, `openssl`"]
fn a_killed_remote_agent_or_a_dead_link_is_a_lost_agent_that_rejoins() {
    let hosts = Hosts::new();
    let run = hosts.secured("zl", 7448, "change-me");
    let (l, cfg) = (&run.out, &run.cfg);
    let (run_id, ep, ld, gc, rc) = run.args.clone();
    // 50 ms ticks: long enough to kill, restart, cut and restore within the run.
    let scenario = ["--particles", "200", "--ticks", "600", "--seed", "3"];
    let swarm = ["--pace", "realtime", "--time-scale", "20"];
    let mut ground = piped(
        hosts.launch(
            &[
                &["--out", &ld, "--run-id", &run_id, "--remote-agent", "2"][..],
                &["--listen", &ep, "--zenoh-config", &gc],
                &scenario,
                &swarm,
            ]
            .concat(),
        ),
    );
    let ground_err = Collected::of(&mut ground);
    let agent_args: Vec<&str> = [
        &[
            "--id",
            "2",
            "--connect",
            &ep,
            "--zenoh-config",
            &rc,
            "--run-id",
            &run_id,
        ][..],
        &scenario,
        &swarm,
    ]
    .concat();
    let (shm1, shm2) = (cfg.path().join("shm1.txt"), cfg.path().join("shm2.txt"));
    let mut first = piped(hosts.agent(&shm1, &agent_args));
    let first_err = Collected::of(&mut first);
    crate::launch::wait_for_rows(l.path(), 20, &mut ground);
    // The ground station listens on its one endpoint and nothing else (no scouting).
    let sockets = |proto: &str| {
        let out = Command::new("ip")
            .args(["netns", "exec", &hosts.ground, "ss", "-Hn", proto])
            .output()
            .unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let tcp = sockets("-tl");
    assert_eq!(tcp.lines().count(), 1, "{tcp}");
    assert!(tcp.contains(&format!("{}:7448", hosts.ground_ip)), "{tcp}");
    assert_eq!(sockets("-ul"), "", "UDP sockets on the ground host");

    // The remote process dies.
    let pid = hosts.remote_agent_pid().expect("the remote agent runs");
    crate::launch::signal(pid, "-KILL");
    ground_err.wait_for("lost agent 2", 1, &mut ground);
    assert!(!first.wait().unwrap().success());
    assert_eq!(read(&shm1), "", "the remote host's /dev/shm");
    drop(first_err);

    // Restarted, it rejoins.
    let mut second = piped(hosts.agent(&shm2, &agent_args));
    let second_err = Collected::of(&mut second);
    ground_err.wait_for("remote agent 2 rejoined", 1, &mut ground);
    std::thread::sleep(Duration::from_millis(500));

    // Its link dies (the lease of 1 s runs out), then comes back.
    hosts.set_link(false);
    ground_err.wait_for("lost agent 2", 2, &mut ground);
    hosts.set_link(true);
    ground_err.wait_for("remote agent 2 rejoined", 2, &mut ground);

    let st = ground.wait().unwrap();
    let err = ground_err.all();
    assert!(st.success(), "launch: {err}\nagent: {}", second_err.all());
    assert!(second.wait().unwrap().success(), "agent: {}", second_err.all());
    assert_eq!(read(&shm2), "", "the remote host's /dev/shm");

    let sum = summary(l.path());
    let lost = sum["swarm"]["lost_agents"].as_array().unwrap().clone();
    assert_eq!(lost.len(), 2, "{lost:?}");
    for e in &lost {
        assert_eq!(e["agent"], 2, "{lost:?}");
        let (noticed, back) = (
            e["noticed_after_tick"].as_u64().unwrap(),
            e["rejoined_after_tick"].as_u64().unwrap(),
        );
        assert!(noticed >= 10 && back >= noticed && back < 600, "{lost:?}");
    }
    // Two runs of missing ticks, neither to the end: the agent was used again after
    // each; the others were not lost.
    let missing = &sum["swarm"]["missing_samples"][2];
    let ranges = missing["ranges"].as_array().unwrap();
    assert!(!ranges.is_empty(), "{missing}");
    assert!(
        ranges.last().unwrap()[1].as_u64().unwrap() < 600,
        "agent 2 was not used again: {missing}"
    );
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
    assert_eq!(hosts.pids(&hosts.remote), Vec::<u32>::new());
    assert_eq!(hosts.pids(&hosts.ground), Vec::<u32>::new());
}

/// Issue 45 across hosts: agent 2 flies from the remote host, and a third host (its
/// own namespace, address and veth pair to the ground host, the same credentials)
/// claims agent 2 before the start and again mid-run. Each claim is refused at once
/// with the one line naming both hosts' addresses, on both sides; the third host's
/// process exits 1 with it; `summary.json` lists both claims; the trace is `run`'s byte
/// for byte. Agent 1 is remote too and flies from the third host (a claim on another
/// index, granted), started once the first claim is refused: it holds the start back
/// until then.
#[test]
#[ignore = "needs root: network namespaces (`ip netns`), `unshare`, `openssl`"]
fn a_third_host_claiming_a_linked_index_is_refused_before_the_start_and_mid_run() {
    let mut hosts = Hosts::new();
    let third_ip = hosts.add_third();
    let remote_ip = format!("{}.2", hosts.ground_ip.rsplit_once('.').unwrap().0);
    let run = hosts.secured("zx", 7450, "change-me");
    let (l, cfg) = (&run.out, &run.cfg);
    let (run_id, ep, ld, gc, rc) = run.args.clone();
    let scenario = ["--particles", "200", "--ticks", "3000", "--seed", "7"];
    let r = tempdir();
    let ran = run_trace(&[&["--method", "proposed"][..], &scenario].concat(), r.path());
    let mut ground = piped(
        hosts.launch(
            &[
                &["--out", &ld, "--run-id", &run_id][..],
                &["--remote-agent", "1", "--remote-agent", "2"],
                &["--listen", &ep, "--zenoh-config", &gc],
                &scenario,
            ]
            .concat(),
        ),
    );
    let ground_err = Collected::of(&mut ground);
    let link = ["--connect", &ep, "--zenoh-config", &rc, "--run-id", &run_id];
    let as_agent = |id: &'static str, extra: &[&'static str]| -> Vec<String> {
        [&["--id", id][..], &link, &scenario, extra]
            .concat()
            .into_iter()
            .map(String::from)
            .collect()
    };
    let shm = |name: &str| cfg.path().join(name);
    let two_args = as_agent("2", &[]);
    let mut two = piped(hosts.agent(&shm("two.txt"), &strs(&two_args)));
    let two_err = Collected::of(&mut two);
    ground_err.wait_for("remote agent 2 linked from", 1, &mut ground);
    let claim_args = as_agent("2", &["--link-timeout-s", "2"]);
    let claim = |name: &str| {
        let mut c = piped(hosts.third_agent(&shm(name), &strs(&claim_args)));
        let e = Collected::of(&mut c);
        (c, e)
    };
    let limit = Duration::from_secs(60);

    // Before the start: refused, and it gives up after its link timeout.
    let (before, before_err) = claim("before.txt");
    let out = wait_at_most(before, limit, "the third host's claim before the start");
    let berr = before_err.all();
    assert_eq!(out.status.code(), Some(1), "{berr}");
    let one_args = as_agent("1", &[]);
    let mut one = piped(hosts.third_agent(&shm("one.txt"), &strs(&one_args)));
    let one_err = Collected::of(&mut one);

    // Mid-run: refused again.
    crate::launch::wait_for_rows(l.path(), 20, &mut ground);
    let (mid, mid_err) = claim("mid.txt");
    let out = wait_at_most(mid, limit, "the third host's claim mid-run");
    let merr = mid_err.all();
    assert_eq!(out.status.code(), Some(1), "{merr}");

    let st = ground.wait().unwrap();
    let gerr = ground_err.all();
    assert!(st.success(), "launch: {gerr}\nagent 2: {}", two_err.all());
    assert!(two.wait().unwrap().success(), "agent 2: {}", two_err.all());
    assert!(one.wait().unwrap().success(), "agent 1: {}", one_err.all());

    let said = refusal_lines(&gerr);
    assert_eq!(said.len(), 2, "{gerr}");
    let prefix = format!("agent 2 is already linked from tls/{remote_ip}:");
    for (line, err) in said.iter().zip([&berr, &merr]) {
        assert!(
            line.starts_with(&prefix) && line.contains(&format!(" since tick 0; refused tls/{third_ip}:")),
            "{line}"
        );
        let told = refusal_lines(err);
        assert!(
            !told.is_empty() && told.iter().all(|l| l == line),
            "{err}\nground: {line}"
        );
        assert!(
            err.trim().lines().last().unwrap().contains(line.as_str()),
            "{err}"
        );
    }
    assert!(
        read(&l.path().join("trace.csv")) == ran,
        "the trace differs from run's"
    );
    let sum = summary(l.path());
    let claims = sum["swarm"]["refused_links"].as_array().unwrap().clone();
    assert_eq!(claims.len(), 2, "{claims:?}");
    assert_eq!(claims[0]["tick"], 0, "{claims:?}");
    assert!(claims[1]["tick"].as_u64().unwrap() >= 20, "{claims:?}");
    for c in &claims {
        assert_eq!(c["agent"], 2, "{claims:?}");
        assert!(
            c["address"]
                .as_str()
                .unwrap()
                .starts_with(&format!("tls/{third_ip}:")),
            "{claims:?}"
        );
        assert!(
            c["held_by"]
                .as_str()
                .unwrap()
                .starts_with(&format!("tls/{remote_ip}:")),
            "{claims:?}"
        );
    }
    assert_eq!(sum["swarm"]["lost_agents"], serde_json::json!([]));
    assert_eq!(sum["swarm"]["rejected_samples"]["duplicate"], 0);
    for f in ["two.txt", "one.txt", "before.txt", "mid.txt"] {
        assert_eq!(read(&shm(f)), "", "{f}: a remote host's /dev/shm");
    }
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// A remote agent with a wrong password is refused: the launcher gives up after its
/// join timeout naming the remote agent, and the agent after its link timeout.
#[test]
#[ignore = "needs root: network namespaces (`ip netns`), `unshare`, `openssl`"]
fn a_wrong_password_is_refused() {
    let hosts = Hosts::new();
    let run = hosts.secured("zp", 7449, "not-the-password");
    let cfg = &run.cfg;
    let (run_id, ep, ld, gc, rc) = run.args.clone();
    let mut ground = piped(
        hosts.launch(
            &[
                &[
                    "--out",
                    &ld,
                    "--run-id",
                    &run_id,
                    "--remote-agent",
                    "2",
                    "--join-timeout-s",
                    "4",
                ][..],
                &["--listen", &ep, "--zenoh-config", &gc],
                &SMALL,
            ]
            .concat(),
        ),
    );
    let ground_err = Collected::of(&mut ground);
    let shm = cfg.path().join("shm.txt");
    let mut agent = piped(
        hosts.agent(
            &shm,
            &[
                &["--id", "2", "--connect", &ep, "--zenoh-config", &rc][..],
                &["--run-id", &run_id, "--link-timeout-s", "6"],
                &SMALL,
            ]
            .concat(),
        ),
    );
    let agent_err = Collected::of(&mut agent);
    assert!(!ground.wait().unwrap().success());
    let err = ground_err.all();
    assert!(
        err.contains(&format!("missing: remote agent 2 (no link on {ep})")),
        "{err}"
    );
    assert!(!agent.wait().unwrap().success());
    let aerr = agent_err.all();
    assert!(
        aerr.contains("no ground station at") && !aerr.contains("linked to the ground"),
        "{aerr}"
    );
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// A remote agent that never connects does not hang the launcher: it fails after the
/// join timeout naming the agent and the endpoint (loopback; no root needed).
#[test]
fn a_remote_agent_that_never_connects_fails_the_launch_after_the_join_timeout() {
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 20000 + std::process::id() % 5000);
    let out = swarmloc(
        &[
            &[
                "launch",
                "--out",
                &s(d.path()),
                "--remote-agent",
                "1",
                "--listen",
                &ep,
            ][..],
            &["--join-timeout-s", "2"],
            &SMALL,
        ]
        .concat(),
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(&format!("missing: remote agent 1 (no link on {ep})")),
        "{err}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("swarmloc agent --id 1 --connect"), "{stdout}");
}

/// Bad link options are input errors: exit 2, one line naming what is wrong.
#[test]
fn bad_link_options_are_input_errors() {
    let d = tempdir();
    let dd = s(d.path());
    let missing_cfg = s(&d.path().join("nope.json5"));
    for (args, want) in [
        (
            vec![
                "launch",
                "--out",
                &dd,
                "--remote-agent",
                "1",
                "--listen",
                "nonsense",
            ],
            "`--listen` is not a Zenoh endpoint",
        ),
        (
            vec![
                "launch",
                "--out",
                &dd,
                "--remote-agent",
                "9",
                "--listen",
                "tcp/127.0.0.1:7447",
            ],
            "`--remote-agent` must be < 4 agents, got 9",
        ),
        (
            vec![
                "launch",
                "--out",
                &dd,
                "--remote-agent",
                "1",
                "--external-agent",
                "1",
                "--listen",
                "tcp/127.0.0.1:7447",
            ],
            "agent 1 cannot be both",
        ),
        (
            vec![
                "launch",
                "--out",
                &dd,
                "--remote-agent",
                "1",
                "--listen",
                "tcp/127.0.0.1:7447",
                "--zenoh-config",
                &missing_cfg,
            ],
            "the Zenoh config",
        ),
        (
            vec!["agent", "--id", "1", "--run-id", "x", "--connect", "nowhere"],
            "`--connect` is not a Zenoh endpoint",
        ),
    ] {
        let out = swarmloc(&args);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
    }
}

/// What comes over the link is judged as a local agent's messages are: a sample with a
/// wrong version reaches the estimator's sample gate and is counted there; a key of
/// another run never arrives; a message for an agent that is not remote, or of the
/// wrong size, is dropped by the bridge (loopback; no root needed). Issue 45: only
/// what carries the id of the link that holds agent 2 is relayed, so the hostile
/// session here attaches agent 2's link id (from the launcher's log) to reach the gate;
/// the same sample without it, or with its own session's id, is dropped by the bridge.
#[test]
fn hostile_messages_over_the_link_meet_the_sample_gate_or_the_bridge() {
    use swarmloc::runtime::remote::link::{self, End};
    use swarmloc_common::wire::{AgentSample, names};
    use zenoh::Wait;
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 30000 + std::process::id() % 5000);
    let run_id = format!("zh-{}", std::process::id());
    let scenario = ["--particles", "200", "--ticks", "60", "--seed", "4"];
    let swarm = ["--pace", "realtime", "--time-scale", "20"];
    let dd = s(d.path());
    let (mut ground, ground_err) = ground_station(&dd, &run_id, &ep, &[&scenario[..], &swarm[..]].concat());
    let mut agent = piped({
        let mut c = Command::new(BIN);
        c.args(["agent", "--id", "2", "--connect", &ep, "--run-id", &run_id])
            .args(scenario)
            .args(swarm);
        c
    });
    let agent_err = Collected::of(&mut agent);
    crate::launch::wait_for_rows(d.path(), 5, &mut ground);

    let text = ground_err.text();
    let (_, after) = text
        .split_once("remote agent 2 linked from ")
        .expect("agent 2's link");
    let (_, after) = after.split_once("(Zenoh session ").unwrap();
    let agent2 = after.split_once(')').unwrap().0.to_string();
    let session = link::open(link::config(None, End::Connect(&ep)).unwrap(), End::Connect(&ep)).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let put = |key: String, bytes: &[u8]| {
        session
            .put(key, bytes.to_vec())
            .attachment(link::attachment(&agent2))
            .wait()
            .unwrap()
    };
    let mut bad = AgentSample::new(3, 2, 0.0, 1.0, 0);
    bad.version = 99;
    put(names::sample(&run_id, 2), bytemuck::bytes_of(&bad));
    // Not from the link that holds agent 2: dropped, however good.
    let good = AgentSample::new(3, 2, 0.0, 1.0, 0);
    session
        .put(names::sample(&run_id, 2), bytemuck::bytes_of(&good).to_vec())
        .wait()
        .unwrap();
    session
        .put(names::sample(&run_id, 2), bytemuck::bytes_of(&good).to_vec())
        .attachment(link::attachment(&link::link_id(&session)))
        .wait()
        .unwrap();
    put(
        names::sample("another-run", 2),
        bytemuck::bytes_of(&AgentSample::new(3, 2, 0.0, 1.0, 0)),
    );
    put(
        names::sample(&run_id, 1),
        bytemuck::bytes_of(&AgentSample::new(3, 1, 0.0, 1.0, 0)),
    );
    put(names::sample(&run_id, 2), &[0u8; 39]);
    session.close().wait().unwrap();

    assert!(ground.wait().unwrap().success(), "{}", ground_err.all());
    assert!(agent.wait().unwrap().success(), "{}", agent_err.all());
    let rejected = &summary(d.path())["swarm"]["rejected_samples"];
    assert_eq!(rejected["version"], 1, "{rejected}");
    assert_eq!(rejected["agent_index"], 0, "{rejected}");
    let err = ground_err.all();
    assert!(err.contains("bridge dropped a message on swarmloc/"), "{err}");
    assert!(err.contains("(not a remote agent;"), "{err}");
    assert!(
        err.contains("a sample of 39 bytes, expected 40 from agent 2"),
        "{err}"
    );
    assert!(
        err.contains("the bridge dropped 1 message(s): not a remote agent"),
        "{err}"
    );
    assert!(
        err.contains(&format!(
            "a message on swarmloc/{run_id}/agent/2/sample from no link id (it is linked from tcp/127.0.0.1:"
        )),
        "{err}"
    );
    assert!(
        err.contains("the bridge dropped 2 message(s): not from the link that holds the agent"),
        "{err}"
    );
}

/// `bench ipc --transport zenoh` on loopback: the Zenoh column's ping-pong runs and
/// writes its figures (the namespace run is the same with `--echo-netns`).
#[test]
fn the_zenoh_ping_pong_bench_runs_and_writes_its_figures() {
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 25000 + std::process::id() % 5000);
    let out = swarmloc_ok(&[
        "bench",
        "ipc",
        "--transport",
        "zenoh",
        "--listen",
        &ep,
        "--sizes",
        "64,1000",
        "--iterations",
        "20",
        "--out",
        &s(d.path()),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("zenoh p50"), "{table}");
    let r: serde_json::Value = serde_json::from_str(&read(&d.path().join("ipc-zenoh.json"))).unwrap();
    let sizes = r["sizes"].as_array().unwrap();
    assert_eq!(sizes.len(), 2, "{r}");
    assert_eq!(sizes[1]["bytes"], 1000);
    for size in sizes {
        assert_eq!(size["zenoh"]["count"], 20, "{r}");
        assert!(size["zenoh"]["p50_us"].as_f64().unwrap() > 0.0, "{r}");
    }
    let bad = swarmloc(&["bench", "ipc", "--transport", "socket", "--listen", &ep]);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
}

/// The stdio shim runs on the remote host too: answering with the simulated agent's
/// recording over a Zenoh link (loopback) reproduces the trace byte for byte.
#[test]
fn a_remote_stdio_shim_answering_with_the_recording_reproduces_the_trace() {
    use std::io::Write;
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let ep = format!("tcp/127.0.0.1:{}", 35000 + std::process::id() % 5000);
    let run_id = format!("zs-{}", std::process::id());
    let dd = s(shimmed.path());
    let (mut launcher, launcher_err) = ground_station(&dd, &run_id, &ep, &SMALL);
    let mut cmd = Command::new(BIN);
    cmd.args([
        "agent",
        "--id",
        "2",
        "--shim",
        "stdio",
        "--connect",
        &ep,
        "--run-id",
        &run_id,
    ])
    .args(SMALL);
    let (asked, shim_out) = drive_stdio_shim(cmd, |t, _, to_shim| {
        writeln!(to_shim, "{}", recorded_answer(t, &samples, &poses)).unwrap();
    });
    assert!(shim_out.status.success(), "{}", stderr(&shim_out));
    assert_eq!(asked, (0..=20).collect::<Vec<u32>>());
    assert!(launcher.wait().unwrap().success(), "{}", launcher_err.all());
    assert_same_trace_and_replays(shimmed.path(), sim.path());
}

/// The Python shim on the remote end (`scripts/shim/agent_shim_zenoh.py`, the
/// `eclipse-zenoh` package), replaying the simulated agent's recording over a Zenoh
/// link (loopback), reproduces the trace byte for byte.
#[test]
fn the_python_shim_over_zenoh_replaying_the_recording_reproduces_the_trace() {
    let python = crate::pyshim::python();
    let (sim, shimmed) = (tempdir(), tempdir());
    let (samples, poses) = simulated_agent2(sim.path());
    let replay = replay_csv(sim.path(), &samples, &poses);
    let ep = format!("tcp/127.0.0.1:{}", 40000 + std::process::id() % 5000);
    let run_id = format!("zy-{}", std::process::id());
    let dd = s(shimmed.path());
    let (mut launcher, launcher_err) = ground_station(&dd, &run_id, &ep, &SMALL);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/shim/agent_shim_zenoh.py");
    let shim = Command::new(&python)
        .arg(&script)
        .args(["--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", "20"])
        .args(["--connect", &ep, "--replay", &s(&replay)])
        .output()
        .unwrap();
    let shim_err = stderr(&shim);
    assert!(shim.status.success(), "{shim_err}\n{}", launcher_err.all());
    assert!(shim_err.contains("agent-2: stopped after tick 20"), "{shim_err}");
    assert!(launcher.wait().unwrap().success(), "{}", launcher_err.all());
    assert_same_trace_and_replays(shimmed.path(), sim.path());
}

/// Issue 26, item 6: a restarted remote agent (loopback) rejoins at the current tick.
/// It flies the ticks it missed without sending their samples (the estimator closed
/// them), so nothing it sends is rejected as a past tick or a duplicate, and the
/// estimator uses it again (loopback; no root needed).
#[test]
fn a_restarted_remote_agent_rejoins_at_the_current_tick_without_replaying_the_past() {
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 55000 + std::process::id() % 5000);
    let run_id = format!("zr-{}", std::process::id());
    let scenario = ["--particles", "200", "--ticks", "150", "--seed", "4"];
    let swarm = ["--pace", "realtime", "--time-scale", "10"];
    let dd = s(d.path());
    let (mut ground, ground_err) = ground_station(&dd, &run_id, &ep, &[&scenario[..], &swarm[..]].concat());
    let agent = || {
        let mut c = Command::new(BIN);
        c.args(["agent", "--id", "2", "--connect", &ep, "--run-id", &run_id])
            .args(scenario)
            .args(swarm);
        piped(c)
    };
    let mut first = agent();
    let first_err = Collected::of(&mut first);
    crate::launch::wait_for_rows(d.path(), 10, &mut ground);
    first.kill().unwrap();
    let _ = first.wait();
    drop(first_err);
    ground_err.wait_for("lost agent 2", 1, &mut ground);
    let mut second = agent();
    let second_err = Collected::of(&mut second);
    ground_err.wait_for("remote agent 2 rejoined", 1, &mut ground);
    assert!(ground.wait().unwrap().success(), "{}", ground_err.all());
    assert!(second.wait().unwrap().success(), "{}", second_err.all());
    let sum = summary(d.path());
    let rejected = &sum["swarm"]["rejected_samples"];
    assert_eq!(rejected["past_tick"], 0, "{rejected}");
    assert_eq!(rejected["duplicate"], 0, "{rejected}");
    let lost = sum["swarm"]["lost_agents"].as_array().unwrap();
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert!(lost[0]["rejoined_after_tick"].is_u64(), "{lost:?}");
    // Used again after the rejoin: its missing ticks, if any (a link that drops at
    // once makes it lost before a deadline passes), end before the last tick.
    let missing = &sum["swarm"]["missing_samples"][2];
    let ranges = missing["ranges"].as_array().unwrap();
    assert!(
        ranges.last().is_none_or(|r| r[1].as_u64().unwrap() < 150),
        "agent 2 was not used again: {missing}"
    );
}

/// Issue 26, item 5: a relative path in a Zenoh config file is relative to the file,
/// not to the working directory; a file it names that is missing is named in a
/// one-line input error; and no message carries a source location of the cargo
/// registry (`at …/usrpwd.rs:76`). Loopback; no root needed.
#[test]
fn zenoh_config_paths_are_relative_to_the_file_and_errors_name_no_source_file() {
    let d = tempdir();
    std::fs::write(d.path().join("users.txt"), "agent2:secret\n").unwrap();
    let good = d.path().join("ground.json5");
    std::fs::write(
        &good,
        r#"{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }"#,
    )
    .unwrap();
    let bad = d.path().join("bad.json5");
    std::fs::write(
        &bad,
        r#"{ transport: { auth: { usrpwd: { dictionary_file: "nope.txt" } } } }"#,
    )
    .unwrap();
    let ep = format!("tcp/127.0.0.1:{}", 60000 + std::process::id() % 5000);
    let launch = |cfg: &Path, out: &str| {
        Command::new(BIN)
            .current_dir("/")
            .args(["launch", "--out", out, "--remote-agent", "1", "--listen", &ep])
            .args(["--join-timeout-s", "1", "--zenoh-config", &s(cfg)])
            .args(SMALL)
            .output()
            .unwrap()
    };
    // Started from another directory, the config's users.txt is found: the launch
    // gets as far as waiting for the agent.
    let out = launch(&good, &s(&d.path().join("a")));
    let err = stderr(&out);
    assert!(err.contains("missing: remote agent 1"), "{err}");
    let out = launch(&bad, &s(&d.path().join("b")));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("transport/auth/usrpwd/dictionary_file = \"nope.txt\"")
            && err.contains(&s(&d.path().join("nope.txt"))),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(!err.contains(".rs:") && !err.contains(".cargo"), "{err}");
}

/// Issue 26, item 5: an agent that finds no ground station says what it found at the
/// endpoint: nothing listening (connection refused), or a listener that refused its
/// session (here: a ground station that wants a password the agent does not give).
/// Loopback; no root needed.
#[test]
fn an_agent_without_a_ground_station_says_what_it_found_at_the_endpoint() {
    let base = 61000 + std::process::id() % 4000;
    let closed = format!("tcp/127.0.0.1:{base}");
    let out = Command::new(BIN)
        .args([
            "agent",
            "--id",
            "1",
            "--connect",
            &closed,
            "--run-id",
            "nobody-zn",
        ])
        .args(["--link-timeout-s", "2"])
        .args(SMALL)
        .output()
        .unwrap();
    let err = stderr(&out);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!("connection refused at {closed}: nothing listens there")),
        "{err}"
    );

    let d = tempdir();
    std::fs::write(d.path().join("users.txt"), "agent1:secret\n").unwrap();
    let cfg = d.path().join("ground.json5");
    std::fs::write(
        &cfg,
        r#"{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }"#,
    )
    .unwrap();
    let ep = format!("tcp/127.0.0.1:{}", base + 1);
    let run_id = format!("zpw-{}", std::process::id());
    let mut c = Command::new(BIN);
    c.args(["launch", "--out", &s(&d.path().join("out")), "--run-id", &run_id])
        .args(["--remote-agent", "1", "--listen", &ep, "--zenoh-config", &s(&cfg)])
        .args(["--join-timeout-s", "8"])
        .args(SMALL);
    let mut ground = piped(c);
    let ground_err = Collected::of(&mut ground);
    let out = Command::new(BIN)
        .args(["agent", "--id", "1", "--connect", &ep, "--run-id", &run_id])
        .args(["--link-timeout-s", "3"])
        .args(SMALL)
        .output()
        .unwrap();
    let err = stderr(&out);
    assert!(!out.status.success());
    assert!(
        err.contains(&format!(
            "a process listens at {ep} but no Zenoh session opened: "
        )) && err.contains("the ground station refused this agent's user name or password"),
        "{err}"
    );
    assert!(!ground.wait().unwrap().success());
    assert!(
        ground_err.all().contains("missing: remote agent 1"),
        "{}",
        ground_err.all()
    );
}

/// A ground station on loopback listening on `listen` with `ground_cfg`, and remote
/// agent 1 connecting to `connect` with `agent_cfg`, a link that is refused: both
/// fail (the agent after its link timeout, the ground station after its join
/// timeout), and this returns their stderr (ground station, agent).
fn refused_link(
    dir: &Path,
    listen: &str,
    ground_cfg: &Path,
    connect: &str,
    agent_cfg: &Path,
) -> (String, String) {
    let port = listen.rsplit(':').next().unwrap();
    let run_id = format!("zr-{}-{port}", std::process::id());
    let mut c = Command::new(BIN);
    c.args(["launch", "--out", &s(&dir.join("out")), "--run-id", &run_id])
        .args([
            "--remote-agent",
            "1",
            "--listen",
            listen,
            "--zenoh-config",
            &s(ground_cfg),
        ])
        .args(["--join-timeout-s", "10"])
        .args(SMALL);
    let mut ground = piped(c);
    let ground_err = Collected::of(&mut ground);
    let mut a = Command::new(BIN);
    a.args(["agent", "--id", "1", "--connect", connect, "--run-id", &run_id])
        .args(["--link-timeout-s", "6", "--zenoh-config", &s(agent_cfg)])
        .args(SMALL);
    let mut agent = piped(a);
    let agent_err = Collected::of(&mut agent);
    let limit = Duration::from_secs(60);
    assert!(!wait_at_most(agent, limit, "the agent").status.success());
    assert!(!wait_at_most(ground, limit, "the ground station").status.success());
    (ground_err.all(), agent_err.all())
}

/// The secured example configuration for a ground station on 127.0.0.1 (TLS and a
/// password), a remote config with `password`, and the agent's config without the
/// certificate authority (only the password).
fn loopback_secured(dir: &Path, password: &str) -> (PathBuf, PathBuf, PathBuf) {
    let (ground, remote) = secured_configs(dir, "127.0.0.1", password);
    let no_ca = dir.join("no-ca.json5");
    std::fs::write(
        &no_ca,
        format!(r#"{{ transport: {{ auth: {{ usrpwd: {{ user: "agent2", password: {password:?} }} }} }} }}"#),
    )
    .unwrap();
    (ground, remote, no_ca)
}

/// Issue 26, item 5: a wrong password names itself on both sides: the ground station
/// says it refused a wrong password (it alone can know that), the agent that the
/// ground station refused its user name or password. On main both said only
/// "missing: remote agent 1 (no link on …)" and "no ground station at … for 6 s".
/// Loopback; `openssl` makes the certificates.
#[test]
fn a_wrong_password_names_itself_at_the_ground_station_and_the_agent() {
    let d = tempdir();
    let (ground, remote, _) = loopback_secured(d.path(), "not-the-password");
    let ep = format!("tls/127.0.0.1:{}", 10000 + std::process::id() % 2000);
    let (gerr, aerr) = refused_link(d.path(), &ep, &ground, &ep, &remote);
    assert!(
        gerr.contains(&format!(
            "missing: remote agent 1 (no link on {ep}); the ground station refused links there"
        )) && gerr.contains("a wrong password"),
        "{gerr}"
    );
    assert!(
        gerr.contains("refused a remote agent's link: a wrong password"),
        "{gerr}"
    );
    assert!(
        aerr.contains("the ground station refused this agent's user name or password"),
        "{aerr}"
    );
    assert!(!gerr.contains(".rs:") && !aerr.contains(".rs:"), "{gerr}\n{aerr}");
}

/// Issue 26, item 5: an agent without the certificate authority names the failed
/// certificate check; the ground station says the agent aborted TLS over its
/// certificate. Loopback; `openssl` makes the certificates.
#[test]
fn an_agent_without_the_certificate_authority_names_the_certificate_on_both_sides() {
    let d = tempdir();
    let (ground, _, no_ca) = loopback_secured(d.path(), "change-me");
    let ep = format!("tls/127.0.0.1:{}", 12000 + std::process::id() % 2000);
    let (gerr, aerr) = refused_link(d.path(), &ep, &ground, &ep, &no_ca);
    assert!(
        aerr.contains("this agent does not trust the ground station's certificate"),
        "{aerr}"
    );
    assert!(
        gerr.contains("the ground station refused links there") && gerr.contains("the agent aborted TLS"),
        "{gerr}"
    );
}

/// Issue 26, item 5: an agent dialling `tcp/` to a `tls/` listener: the ground station
/// says a connection did not speak TLS, the agent that its handshake got no Zenoh
/// answer. Loopback; `openssl` makes the certificates.
#[test]
fn plain_tcp_against_a_tls_listener_names_itself_on_both_sides() {
    let d = tempdir();
    let (ground, remote, _) = loopback_secured(d.path(), "change-me");
    let port = 14000 + std::process::id() % 2000;
    let (listen, connect) = (format!("tls/127.0.0.1:{port}"), format!("tcp/127.0.0.1:{port}"));
    let (gerr, aerr) = refused_link(d.path(), &listen, &ground, &connect, &remote);
    assert!(
        gerr.contains("the ground station refused links there") && gerr.contains("does not speak TLS"),
        "{gerr}"
    );
    assert!(aerr.contains("did not answer the Zenoh handshake"), "{aerr}");
}

/// Issue 26, item 5: the Python Zenoh shim checks the files its config names as the
/// Rust side does: a missing one is a one-line error (exit 2) naming the key and the
/// path it looked at, relative to the config file (run from another directory).
#[test]
fn the_python_zenoh_shim_names_a_missing_file_of_its_config() {
    let python = crate::pyshim::python();
    let d = tempdir();
    let cfg = d.path().join("remote.json5");
    std::fs::write(
        &cfg,
        r#"{ transport: { link: { tls: { root_ca_certificate: "ca.pem" } } } }"#,
    )
    .unwrap();
    let replay = d.path().join("replay.csv");
    std::fs::write(&replay, "tick,bank_rad,snr\n").unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/shim/agent_shim_zenoh.py");
    let out = Command::new(&python)
        .current_dir("/")
        .arg(&script)
        .args(["--run-id", "pyz-cfg", "--id", "1", "--agents", "4"])
        .args(["--connect", "tls/127.0.0.1:9", "--replay", &s(&replay)])
        .args(["--zenoh-config", &s(&cfg), "--link-timeout-s", "2"])
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("transport/link/tls/root_ca_certificate = \"ca.pem\"")
            && err.contains(&format!("{} is not a file", s(&d.path().join("ca.pem")))),
        "{err}"
    );
}

/// Issue 26, item 3's gap: remote agent 2's ports are held by the launcher's own
/// bridge, so a ready event for it from any process on the ground station's host
/// passed the port check. It is now believed only when the bridge relayed it (the
/// agent's liveliness token came over the bridge's Zenoh session): a forged one, sent
/// here once the launcher's bridge is up, is ignored with a warning, the swarm never
/// starts and the launch fails at its join timeout naming agent 2. On main
/// the first forged event started the swarm without agent 2. Loopback.
#[test]
fn a_remote_agents_ready_event_from_a_local_process_is_not_believed() {
    use iceoryx2::prelude::EventId;
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 16000 + std::process::id() % 2000);
    let run_id = format!("zforge-{}", std::process::id());
    let mut c = Command::new(BIN);
    c.args(["launch", "--out", &s(d.path()), "--run-id", &run_id])
        .args(["--remote-agent", "2", "--listen", &ep, "--join-timeout-s", "4"])
        .args(SMALL);
    let mut ground = c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let out = ground.stdout.take().unwrap();
    let waiting = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let w = Arc::clone(&waiting);
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if line.contains("remote agent 2: join run") {
                w.store(true, Ordering::SeqCst);
            }
        }
    });
    let err = Collected::of(&mut ground);
    let start = Instant::now();
    let mut forger = None;
    let mut sent = 0;
    while ground.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = ground.kill();
            panic!("the launch did not end:\n{}", err.text());
        }
        if waiting.load(Ordering::SeqCst) && forger.is_none() {
            // Once: the launcher's ready listener exists (the bridge is up), and the
            // event waits in it for the barrier. The notifier goes at once (the run's
            // processes need the ready service's n + 2).
            let mut ipc = swarmloc::runtime::ipc::Ipc::new(&run_id, 4, "forger").unwrap();
            let n = ipc.ready_notifier().unwrap();
            n.notify_with_custom_event_id(EventId::new(swarmloc_common::wire::ready_id::AGENT_BASE + 2))
                .unwrap();
            drop(n);
            sent += 1;
            forger = Some(ipc);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(forger);
    assert!(!ground.wait().unwrap().success());
    let err = err.all();
    assert!(sent > 0, "no ready event was sent:\n{err}");
    assert!(
        err.contains(&format!("missing: remote agent 2 (no link on {ep})")),
        "{err}"
    );
    assert!(
        err.contains("ignored a ready event for") && err.contains("the bridge did not relay it"),
        "{err}"
    );
    assert!(!err.contains("never sent"), "{err}");
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The one refusal line of issue 45 in `text` ("agent I is already linked from A since
/// tick K; refused B"), each time it appears.
fn refusal_lines(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| {
            let k = l.find(" is already linked from ")?;
            let start = l[..k].rfind("agent ")?;
            let rest = &l[start..];
            let r = rest.find("; refused ")? + "; refused ".len();
            let end = rest[r..].find([' ', ')']).map_or(rest.len(), |e| r + e);
            Some(rest[..end].to_string())
        })
        .collect()
}

/// A remote agent on loopback: `swarmloc agent --id ID --connect EP --run-id RUN` with
/// `extra`, its stderr collected.
fn remote_agent(ep: &str, run_id: &str, id: &str, extra: &[&str]) -> (Child, Collected) {
    let mut c = Command::new(BIN);
    c.args(["agent", "--id", id, "--connect", ep, "--run-id", run_id])
        .args(extra);
    let mut child = piped(c);
    let err = Collected::of(&mut child);
    (child, err)
}

/// Issue 45, the reproduction: two processes set up as agent 2 (the second with
/// another seed: another aircraft) link to one ground station on plain TCP. The first
/// link holds index 2; the second is refused at once with one line on both sides,
/// flies nothing and exits 1 with that line; the trace is `run`'s byte for byte and
/// `summary.json` names the refused claim. On main both flew, the trace differed from
/// its first tick and the summary said only "99 duplicate". Agent 1 is remote too, so
/// the swarm starts once the second claim is in (the namespace test claims mid-run as
/// well). Loopback.
#[test]
fn a_second_agent_claiming_a_linked_index_is_refused_and_the_trace_is_runs() {
    let (d, r) = (tempdir(), tempdir());
    let scenario = ["--particles", "300", "--ticks", "100", "--seed", "5"];
    let ran = run_trace(&[&["--method", "proposed"][..], &scenario].concat(), r.path());
    let ep = format!("tcp/127.0.0.1:{}", 45000 + std::process::id() % 3000);
    let run_id = format!("zd-{}", std::process::id());
    let mut c = Command::new(BIN);
    c.args(["launch", "--out", &s(d.path()), "--run-id", &run_id])
        .args(["--remote-agent", "1", "--remote-agent", "2", "--listen", &ep])
        .args(scenario);
    let mut ground = piped(c);
    let ground_err = Collected::of(&mut ground);
    let (mut first, first_err) = remote_agent(&ep, &run_id, "2", &scenario);
    ground_err.wait_for("remote agent 2 linked from", 1, &mut ground);
    let other = ["--particles", "300", "--ticks", "100", "--seed", "6"];
    let (second, second_err) = remote_agent(
        &ep,
        &run_id,
        "2",
        &[&other[..], &["--link-timeout-s", "5"]].concat(),
    );
    ground_err.wait_for("is already linked from", 1, &mut ground);
    let (mut one, one_err) = remote_agent(&ep, &run_id, "1", &scenario);

    let limit = Duration::from_secs(60);
    let refused = wait_at_most(second, limit, "the refused agent");
    let refused_err = second_err.all();
    assert_eq!(refused.status.code(), Some(1), "{refused_err}");
    assert!(ground.wait().unwrap().success(), "{}", ground_err.all());
    assert!(first.wait().unwrap().success(), "{}", first_err.all());
    assert!(one.wait().unwrap().success(), "{}", one_err.all());

    // One line, the same on both sides, naming both links' addresses.
    let gerr = ground_err.all();
    let said = refusal_lines(&gerr);
    assert_eq!(said.len(), 1, "{gerr}");
    let line = &said[0];
    assert!(
        line.starts_with("agent 2 is already linked from tcp/127.0.0.1:")
            && line.contains(" since tick 0; refused tcp/127.0.0.1:"),
        "{line}"
    );
    let told = refusal_lines(&refused_err);
    assert!(
        !told.is_empty() && told.iter().all(|l| l == line),
        "{refused_err}\nground: {line}"
    );
    // Its error (the last line) is that line.
    let last = refused_err.trim().lines().last().unwrap();
    assert!(last.contains(line.as_str()), "{refused_err}");
    assert!(!refused_err.contains("stopped after tick"), "{refused_err}");

    assert!(
        read(&d.path().join("trace.csv")) == ran,
        "the trace differs from run's"
    );
    let sum = summary(d.path());
    let rejected = &sum["swarm"]["rejected_samples"];
    assert_eq!(rejected["duplicate"], 0, "{rejected}");
    let (held_by, address) = line
        .strip_prefix("agent 2 is already linked from ")
        .unwrap()
        .split_once(" since tick 0; refused ")
        .unwrap();
    assert_ne!(held_by, address);
    let claims = &sum["swarm"]["refused_links"];
    assert_eq!(claims.as_array().map(Vec::len), Some(1), "{claims}");
    let c = &claims[0];
    assert_eq!(c["agent"], 2, "{claims}");
    assert_eq!(c["address"], address, "{claims}");
    assert_eq!(c["tick"], 0, "{claims}");
    assert_eq!(c["held_by"], held_by, "{claims}");
    assert_eq!(c["held_since_tick"], 0, "{claims}");
    assert!(c["zid"].as_str().is_some_and(|z| !z.is_empty()), "{claims}");
    assert_eq!(sum["swarm"]["lost_agents"], serde_json::json!([]));
    assert_eq!(iceoryx2_files(&run_id), Vec::<PathBuf>::new());
}

/// Issue 45: an agent restarted while its old process still runs and is linked is
/// refused until the old link closes, then takes the index and joins the running swarm
/// as a restarted agent does (the ground station counts agent 2 lost and rejoined);
/// nothing it sends is a past tick or a duplicate, and the estimator uses it again.
/// Loopback.
#[test]
fn a_restarted_agent_whose_old_process_is_still_linked_joins_once_that_link_closes() {
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 48000 + std::process::id() % 3000);
    let run_id = format!("zo-{}", std::process::id());
    let scenario = ["--particles", "200", "--ticks", "150", "--seed", "4"];
    let swarm = ["--pace", "realtime", "--time-scale", "10"];
    let dd = s(d.path());
    let (mut ground, ground_err) = ground_station(&dd, &run_id, &ep, &[&scenario[..], &swarm[..]].concat());
    let args = [&scenario[..], &swarm[..]].concat();
    let (mut old, old_err) = remote_agent(&ep, &run_id, "2", &args);
    crate::launch::wait_for_rows(d.path(), 10, &mut ground);
    let (mut new, new_err) = remote_agent(&ep, &run_id, "2", &args);
    ground_err.wait_for("is already linked from", 1, &mut ground);
    new_err.wait_for("is already linked from", 1, &mut new);
    // The old process still flies: the swarm has lost nobody.
    assert!(
        !ground_err.text().contains("lost agent 2"),
        "{}",
        ground_err.text()
    );
    old.kill().unwrap();
    let _ = old.wait();
    drop(old_err);
    ground_err.wait_for("lost agent 2", 1, &mut ground);
    ground_err.wait_for("remote agent 2 rejoined", 1, &mut ground);
    assert!(ground.wait().unwrap().success(), "{}", ground_err.all());
    assert!(new.wait().unwrap().success(), "{}", new_err.all());
    let nerr = new_err.all();
    assert!(
        nerr.contains("the ground station now takes this link for agent 2"),
        "{nerr}"
    );
    let sum = summary(d.path());
    let claims = sum["swarm"]["refused_links"].as_array().unwrap().clone();
    assert_eq!(claims.len(), 1, "{claims:?}");
    assert!(claims[0]["tick"].as_u64().unwrap() >= 10, "{claims:?}");
    let rejected = &sum["swarm"]["rejected_samples"];
    assert_eq!(rejected["past_tick"], 0, "{rejected}");
    assert_eq!(rejected["duplicate"], 0, "{rejected}");
    let lost = sum["swarm"]["lost_agents"].as_array().unwrap();
    assert_eq!(lost.len(), 1, "{lost:?}");
    assert!(lost[0]["rejoined_after_tick"].is_u64(), "{lost:?}");
    let missing = &sum["swarm"]["missing_samples"][2];
    let ranges = missing["ranges"].as_array().unwrap();
    assert!(
        ranges.last().is_none_or(|r| r[1].as_u64().unwrap() < 150),
        "agent 2 was not used again: {missing}"
    );
}

/// Issue 45 in the Python shim (`agent_shim_zenoh.py`): claiming agent 2 while a
/// `swarmloc agent` holds it, it is refused with the ground station's line, flies
/// nothing, and exits 1 with that line after its link timeout; the swarm then starts
/// (agent 1, remote too, holds the start back until then) and `summary.json` names the
/// claim. Loopback.
#[test]
fn the_python_zenoh_shim_claiming_a_linked_index_is_refused_with_the_line() {
    let python = crate::pyshim::python();
    let d = tempdir();
    let ep = format!("tcp/127.0.0.1:{}", 51000 + std::process::id() % 3000);
    let run_id = format!("zpy-{}", std::process::id());
    let mut c = Command::new(BIN);
    c.args(["launch", "--out", &s(d.path()), "--run-id", &run_id])
        .args(["--remote-agent", "1", "--remote-agent", "2", "--listen", &ep])
        .args(SMALL);
    let mut ground = piped(c);
    let ground_err = Collected::of(&mut ground);
    let (mut holder, holder_err) = remote_agent(&ep, &run_id, "2", &SMALL);
    ground_err.wait_for("remote agent 2 linked from", 1, &mut ground);
    let replay = d.path().join("replay.csv");
    std::fs::write(&replay, "tick,bank_rad,snr\n").unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/shim/agent_shim_zenoh.py");
    let mut shim = Command::new(&python);
    shim.arg(&script)
        .args(["--run-id", &run_id, "--id", "2", "--agents", "4", "--ticks", "20"])
        .args(["--connect", &ep, "--replay", &s(&replay), "--link-timeout-s", "2"]);
    let out = wait_at_most(piped(shim), Duration::from_secs(60), "the Python shim");
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let (mut one, one_err) = remote_agent(&ep, &run_id, "1", &SMALL);
    assert!(ground.wait().unwrap().success(), "{}", ground_err.all());
    assert!(holder.wait().unwrap().success(), "{}", holder_err.all());
    assert!(one.wait().unwrap().success(), "{}", one_err.all());
    let said = refusal_lines(&ground_err.all());
    assert_eq!(said.len(), 1, "{}", ground_err.all());
    let told = refusal_lines(&err);
    assert_eq!(told.len(), 2, "said once, then its error: {err}");
    assert!(told.iter().all(|l| *l == said[0]), "{err}\nground: {}", said[0]);
    assert!(
        err.trim()
            .lines()
            .last()
            .unwrap()
            .contains("that link was still there after 2 s"),
        "{err}"
    );
    let claims = &summary(d.path())["swarm"]["refused_links"];
    assert_eq!(claims.as_array().map(Vec::len), Some(1), "{claims}");
    assert_eq!(claims[0]["agent"], 2, "{claims}");
}

/// Issue 41: a free-running MAVLink aircraft flown from the remote host, 500 m from its
/// scenario start when the swarm starts, reports its fix as its start over Zenoh: the
/// ground station's estimator takes it as agent 2's prior, as it does for a local one.
#[cfg(feature = "mavlink")]
#[test]
#[ignore = "needs root: network namespaces (`ip netns`), `unshare`, `openssl`"]
fn a_free_running_remote_aircraft_takes_its_fix_as_its_prior_over_zenoh() {
    use crate::mavlink::vehicle_args;
    let hosts = Hosts::new();
    let run = hosts.secured("zfix", 7447, "change-me");
    let (l, cfg) = (&run.out, &run.cfg);
    let (run_id, ep, ld, gc, rc) = run.args.clone();
    let scen = s(&Path::new(env!("CARGO_MANIFEST_DIR")).join("common/scenarios/jsbsim-c172.toml"));
    let trial = [
        "--scenario",
        &scen,
        "--particles",
        "300",
        "--ticks",
        "20",
        "--seed",
        "3",
    ];
    let pace = ["--pace", "realtime", "--time-scale", "2"];
    let mut launch = hosts.launch(
        &[
            &["--out", &ld, "--run-id", &run_id, "--remote-agent", "2"][..],
            &["--listen", &ep, "--zenoh-config", &gc, "--join-timeout-s", "60"],
            &trial,
            &pace,
        ]
        .concat(),
    );
    let mut ground = piped({
        launch.stdin(Stdio::null());
        launch
    });
    let ground_err = Collected::of(&mut ground);
    // The vehicle on the remote host, 400 m east and 300 m north of agent 2's scenario
    // start (500, -1400), flying on its own clock twice as fast as the wall's.
    let port = 14_550;
    let mut vehicle = Command::new("ip")
        .args(["netns", "exec", &hosts.remote])
        .arg(crate::pyshim::python())
        .args(vehicle_args(
            &scen,
            2,
            &[
                "--clock",
                "free",
                "--speedup",
                "2",
                "--start-offset-m",
                "400",
                "300",
                "--mavlink",
                &format!("udpout:127.0.0.1:{port}"),
            ],
        ))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let vehicle_err = Collected::of(&mut vehicle);
    let shm = cfg.path().join("remote-shm.txt");
    let addr = format!("udpin:127.0.0.1:{port}");
    let mut agent = piped(
        hosts.agent(
            &shm,
            &[
                &["--id", "2", "--shim", "mavlink", "--mavlink", &addr][..],
                &["--connect", &ep, "--zenoh-config", &rc, "--run-id", &run_id],
                &trial,
            ]
            .concat(),
        ),
    );
    let agent_err = Collected::of(&mut agent);
    let st = ground.wait().unwrap();
    assert!(
        st.success(),
        "launch: {}\nagent: {}\nvehicle: {}",
        ground_err.all(),
        agent_err.all(),
        vehicle_err.text()
    );
    assert!(agent.wait().unwrap().success(), "agent: {}", agent_err.all());
    // The start came over the link: it is agent 2's prior and in the input log.
    let inputs = read(&l.path().join("inputs.csv"));
    assert!(inputs.contains("proposed,0,start_x_m,2,900,"), "{inputs}");
    assert!(inputs.contains("proposed,0,start_y_m,2,-1100,"), "{inputs}");
    let trace = read(&l.path().join("trace.csv"));
    let mut lines = trace.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|r| r.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .collect();
    let (ex, ey, tx, ty) = (col("est_x_2"), col("est_y_2"), col("true_x_2"), col("true_y_2"));
    assert_eq!((rows[0][tx], rows[0][ty]), (900.0, -1100.0));
    assert!(
        (rows[0][ex] - 900.0).abs() < 1e-6 && (rows[0][ey] + 1100.0).abs() < 1e-6,
        "{:?}",
        rows[0]
    );
    // The filter follows the aircraft from there (free-running, so not the same bytes
    // twice: 118 m in one run here); with the scenario's start, 500 m off, as
    // its prior the lockstep flight from this fix ends 577 m off (docs/mavlink.md).
    let err = (rows[20][ex] - rows[20][tx]).hypot(rows[20][ey] - rows[20][ty]);
    assert!(err < 250.0, "agent 2 ends {err} m from its estimate");
    let sum = summary(l.path());
    assert_eq!(sum["swarm"]["remote_agents"], serde_json::json!([2]));
    assert_eq!(sum["swarm"]["lost_agents"], serde_json::json!([]));
    assert_eq!(read(&shm), "", "the remote host's /dev/shm");
}
