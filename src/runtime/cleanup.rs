//! The iceoryx2 files of a run: finding them by prefix and removing them, including
//! what runs whose launcher died left behind.

use std::path::{Path, PathBuf};

/// The library's default root path, where runs of earlier versions kept their nodes
/// and configs: still searched, for what such a run left behind.
const OLD_ROOT: &str = "/tmp/iceoryx2";

/// The iceoryx2 file locations: shared memory, which holds the root path
/// ([`swarmloc_common::wire::ICEORYX2_ROOT`]: configs, nodes, event sockets), and the
/// old root path.
fn iceoryx2_dirs() -> Vec<PathBuf> {
    vec![PathBuf::from("/dev/shm"), PathBuf::from(OLD_ROOT)]
}

/// Whether `dir` is a root path's `nodes` directory.
fn is_nodes_dir(dir: &Path) -> bool {
    let root = swarmloc_common::wire::ICEORYX2_ROOT.trim_end_matches('/');
    [root, OLD_ROOT].iter().any(|r| dir == Path::new(r).join("nodes"))
}

/// Every file or directory under the iceoryx2 locations whose name starts with `prefix`.
pub fn files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    fn walk(dir: &Path, prefix: &str, depth: u32, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name();
            let name = name.to_string_lossy();
            if name.starts_with(prefix) {
                out.push(p);
            } else if depth < 4 && e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&p, prefix, depth + 1, out);
            }
        }
    }
    let mut out = Vec::new();
    for d in iceoryx2_dirs() {
        walk(&d, prefix, 0, &mut out);
    }
    out
}

/// Removes `paths`; a directory of the root path that this leaves empty (iceoryx2
/// keeps a node's files in a directory named by the node id, not the prefix) goes too.
pub fn remove_paths(paths: &[PathBuf]) -> usize {
    let mut n = 0;
    for p in paths {
        let r = if p.is_dir() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        n += usize::from(r.is_ok());
        if let Some(parent) = p.parent()
            && parent.parent().is_some_and(is_nodes_dir)
        {
            // Fails, harmlessly, while the directory holds anything else.
            let _ = std::fs::remove_dir(parent);
        }
    }
    n
}

/// Removes what runs whose launcher is dead left behind (a launcher killed with
/// SIGKILL cleans nothing). Only names of the form `swl_<pid>-<hex>_…` are considered.
pub fn remove_stale_runs() -> usize {
    let mut stale = Vec::new();
    for p in files_with_prefix("swl_") {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let Some(pid) = name
            .strip_prefix("swl_")
            .and_then(|r| r.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !Path::new(&format!("/proc/{pid}")).exists() {
            stale.push(p);
        }
    }
    remove_paths(&stale)
}

/// Removes every iceoryx2 file named under `prefix` (the library leaves one management
/// file per prefix behind, and a crash leaves more); returns how many went.
pub fn remove_prefix(prefix: &str) -> usize {
    remove_paths(&files_with_prefix(prefix))
}
