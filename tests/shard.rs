//! `montecarlo --shard I/N` and `montecarlo merge`, without a cluster: merged shards
//! equal the unsharded study byte for byte (N = 1, 3, 7), bad merges are refused
//! with one line and write nothing, and a shard is requeue-safe.

use crate::util::*;
use std::path::{Path, PathBuf};

/// The arguments of the small study ([`SMALL_STUDY`], 7 trials) with `extra`.
fn small(extra: &[&str]) -> Vec<String> {
    study_args(SMALL_STUDY_TRIALS, &SMALL_STUDY, extra)
}

fn study(out: &Path, extra: &[&str]) {
    study_into(&small(extra), out);
}

fn shard(out: &Path, i: usize, n: usize, extra: &[&str]) -> std::process::Output {
    let spec = format!("{i}/{n}");
    let mut a: Vec<&str> = extra.to_vec();
    a.extend_from_slice(&["--shard", &spec]);
    study_into(&small(&a), out)
}

fn merge(out: &Path, shards: &[PathBuf]) -> std::process::Output {
    let mut a = vec![
        "montecarlo".to_string(),
        "merge".into(),
        out.display().to_string(),
    ];
    a.extend(shards.iter().map(|p| p.display().to_string()));
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    swarmloc(&a)
}

/// Shards 0..n of the study into `base/shard-i`.
fn shards(base: &Path, n: usize) -> Vec<PathBuf> {
    (0..n)
        .map(|i| {
            let d = base.join(format!("shard-{i}"));
            shard(&d, i, n, &[]);
            d
        })
        .collect()
}

#[test]
fn merged_shards_equal_the_unsharded_study_byte_for_byte() {
    let d = tempdir();
    let full = d.path().join("full");
    study(&full, &[]);
    assert!(full.join("snapshots.png").exists() && full.join("target_error.svg").exists());
    for n in [1, 3, 7] {
        let base = d.path().join(format!("n{n}"));
        let dirs = shards(&base, n);
        let merged = base.join("merged");
        let out = merge(&merged, &dirs);
        assert!(out.status.success(), "merge of {n} shards: {}", stderr(&out));
        assert_same_study(&full, &merged);
        let info: serde_json::Value = serde_json::from_str(&read(&merged.join("study.json"))).unwrap();
        assert_eq!(info["shards"]["count"], n);
        assert_eq!(info["interrupted"], false);
    }
    // Shard 1 of 3 holds trials 1 and 4, every level and method, with their seeds.
    let m: serde_json::Value =
        serde_json::from_str(&read(&d.path().join("n3/shard-1/manifest.json"))).unwrap();
    assert_eq!(m["trials"], serde_json::json!([1, 4]));
    assert_eq!(m["seeds"], serde_json::json!([1, 4]));
    assert_eq!(
        read(&d.path().join("n3/shard-1/rows.csv")).lines().count(),
        1 + 2 * 2 * 3 * 21,
        "2 trials x 2 levels x 3 methods x ticks 0..=20"
    );
}

/// Runs a merge that must be refused: exit 2, one line that contains `names`, and
/// OUT not created.
fn assert_refused(shards: &[PathBuf], names: &[&str]) {
    let d = tempdir();
    let out_dir = d.path().join("merged");
    let out = merge(&out_dir, shards);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    for n in names {
        assert!(err.contains(n), "{err:?} does not name {n:?}");
    }
    assert!(!out_dir.exists(), "a refused merge wrote {}", out_dir.display());
}

#[test]
fn bad_merges_are_refused_with_one_line_naming_the_shard() {
    let d = tempdir();
    let dirs = shards(&d.path().join("s"), 3);
    // A shard missing.
    assert_refused(&[dirs[0].clone(), dirs[2].clone()], &["shard 1/3 is missing"]);
    // One twice (the same directory, or a copy of it).
    let copy = d.path().join("copy-of-1");
    std::fs::create_dir(&copy).unwrap();
    for e in std::fs::read_dir(&dirs[1]).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), copy.join(e.file_name())).unwrap();
    }
    let one = dirs[1].display().to_string();
    assert_refused(
        &[dirs[0].clone(), dirs[1].clone(), copy.clone(), dirs[2].clone()],
        &["shard 1/3 is given twice", &one, &copy.display().to_string()],
    );
    // A shard of another scenario (three agents).
    let other = d.path().join("other-1");
    shard(&other, 1, 3, &["--agents", "3"]);
    assert_refused(
        &[dirs[0].clone(), other.clone(), dirs[2].clone()],
        &[&other.display().to_string(), "another scenario"],
    );
    // A shard of another split (4 shards).
    let four = d.path().join("four-1");
    shard(&four, 1, 4, &[]);
    assert_refused(
        &[dirs[0].clone(), four.clone(), dirs[2].clone()],
        &[&four.display().to_string(), "shard count 4, expected 3"],
    );
    // A directory that is no finished shard, and a changed rows file.
    let empty = d.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    assert_refused(
        &[dirs[0].clone(), empty.clone(), dirs[2].clone()],
        &[&empty.display().to_string(), "not a finished shard"],
    );
    let rows = copy.join("rows.csv");
    let text = read(&rows);
    std::fs::write(&rows, text.replacen(",20,", ",20,1", 1)).unwrap();
    assert_refused(
        &[dirs[0].clone(), copy.clone(), dirs[2].clone()],
        &[&copy.display().to_string(), "rows.csv does not match"],
    );
    // OUT may not be one of the shards.
    let out = merge(&dirs[0], &dirs);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}

#[test]
fn shard_options_are_checked() {
    let d = tempdir();
    let out = d.path().display().to_string();
    for (args, msg) in [
        (vec!["--shard", "3/3", "--out", &out], "expected I/N"),
        (vec!["--shard", "1", "--out", &out], "expected I/N"),
        (vec!["--shard", "0/8", "--out", &out], "8 shards for 7 trials"),
        (vec!["--shard", "0/3"], "needs `--out DIR`"),
    ] {
        let a = small(&args);
        let o = swarmloc(&a.iter().map(String::as_str).collect::<Vec<_>>());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(msg), "{args:?}: {}", stderr(&o));
    }
}

/// A finished shard is not run again; an interrupted one (SIGINT, or a torn last
/// write as a SIGKILL leaves) resumes with the runs that finished, and the merge is
/// still the unsharded study.
#[test]
fn a_shard_is_requeue_safe() {
    let d = tempdir();
    let dirs = shards(&d.path().join("s"), 2);
    let manifest = std::fs::read(dirs[0].join("manifest.json")).unwrap();
    let again = shard(&dirs[0], 0, 2, &[]);
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("already finished"),
        "{}",
        String::from_utf8_lossy(&again.stdout)
    );
    assert_eq!(std::fs::read(dirs[0].join("manifest.json")).unwrap(), manifest);

    // Interrupt shard 1 of a slower study once some runs are logged.
    let s1 = d.path().join("slow-1");
    // Seven trials at two levels, slower: 400 particles, 40 ticks, one worker.
    let slow_options = [
        "--noise",
        "0,2",
        "--particles",
        "400",
        "--ticks",
        "40",
        "--jobs",
        "1",
    ];
    let slow = |extra: &[&str], out: &Path| -> Vec<String> {
        let mut a = study_args(SMALL_STUDY_TRIALS, &slow_options, extra);
        a.extend(["--out".to_string(), s(out)]);
        a
    };
    let run_ok = |a: Vec<String>| {
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        swarmloc_ok(&a)
    };
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_swarmloc"))
        .args(slow(&["--shard", "1/2"], &s1))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let partial = s1.join("rows.partial.csv");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while !std::fs::read_to_string(&partial).is_ok_and(|t| t.matches("#done").count() >= 2) {
        if std::time::Instant::now() > deadline {
            let _ = std::process::Command::new("kill")
                .args(["-KILL", &child.id().to_string()])
                .status();
            panic!("no run logged in 120 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let err = stderr(&out);
    if out.status.success() {
        // It finished before the signal took effect: nothing left to resume.
        assert!(s1.join("manifest.json").exists(), "{err}");
    } else {
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains("interrupted"), "{err}");
        assert!(!s1.join("manifest.json").exists());
        // A torn last write, as a SIGKILL mid-write would leave.
        let mut text = read(&partial);
        text.push_str("0,1,pf-only,0,0.12");
        std::fs::write(&partial, text).unwrap();
        let resumed = run_ok(slow(&["--shard", "1/2"], &s1));
        let kept = stderr(&resumed);
        assert!(kept.contains(" kept from an earlier attempt"), "{kept}");
        assert!(
            !kept.contains("(0 kept"),
            "the resumed shard kept nothing: {kept}"
        );
        assert!(
            !partial.exists(),
            "the partial log is removed once the shard is finished"
        );
    }
    // Merged with shard 0 of the same study, it is the unsharded study.
    let s0 = d.path().join("slow-0");
    run_ok(slow(&["--shard", "0/2"], &s0));
    let slow_full = d.path().join("slow-full");
    run_ok(slow(&[], &slow_full));
    let merged = d.path().join("slow-merged");
    let out = merge(&merged, &[s0, s1]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_same_study(&slow_full, &merged);
}
