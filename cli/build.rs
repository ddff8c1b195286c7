//! Puts the commit evsil was built from into its version (`EVSIL_BUILD`,
//! printed by `evsil --version`), so that a Ray sweep can tell a worker
//! running another build from its own (sweep/src/ray.rs) and a run's
//! summary says what made it: `0.1.0 (git 0123abcd4567)`, with `-dirty` when
//! tracked files differ from that commit. Outside a git checkout (a source
//! archive) the version is the crate's alone.

use std::path::{Path, PathBuf};
use std::process::Command;

/// What the evsil binary is built from besides the workspace's crates,
/// relative to the workspace root: a change there may change the binary, so
/// the dirty mark is computed again.
const SOURCES: &[&str] = &["Cargo.toml", "Cargo.lock", "cli/src", "cli/Cargo.toml"];

/// The folders of the workspace's own crates, as `[workspace.dependencies]`
/// names them (`evsil-dbc = { path = "dbc" }`): a crate added there is
/// watched without a change here.
fn crate_dirs(manifest: &str) -> Vec<String> {
    manifest
        .lines()
        .filter_map(|l| l.split_once("path = \"").and_then(|(_, rest)| rest.split_once('"')))
        .map(|(path, _)| path.to_string())
        .collect()
}

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).current_dir(root).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    println!("cargo:rerun-if-changed=build.rs");
    let root = std::env::var_os("CARGO_MANIFEST_DIR").map(|d| Path::new(&d).join(".."));
    let build = root.as_deref().and_then(|root| {
        let commit = git(root, &["rev-parse", "--short=12", "HEAD"]).filter(|c| !c.is_empty())?;
        // The git directory as git resolves it (a worktree's `.git` is a file).
        if let Some(dir) = git(root, &["rev-parse", "--absolute-git-dir"]) {
            watch_head(Path::new(&dir));
        }
        let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap_or_default();
        let dirs = crate_dirs(&manifest);
        for s in SOURCES.iter().copied().chain(dirs.iter().map(String::as_str)) {
            let p = root.join(s);
            if p.exists() {
                println!("cargo:rerun-if-changed={}", p.display());
            }
        }
        let dirty =
            git(root, &["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
        Some(format!("{version} (git {commit}{})", if dirty { "-dirty" } else { "" }))
    });
    println!("cargo:rustc-env=EVSIL_BUILD={}", build.unwrap_or(version));
}

/// Reruns this script when HEAD moves: HEAD itself, its reflog (written on
/// every commit and checkout, also when the branch lives in packed-refs),
/// the branch it names, packed refs. Only files that exist (Cargo reruns on
/// every build for a missing one).
fn watch_head(git_dir: &Path) {
    let head = git_dir.join("HEAD");
    let mut watch: Vec<PathBuf> = vec![head.clone(), git_dir.join("logs/HEAD"), git_dir.join("packed-refs")];
    if let Ok(text) = std::fs::read_to_string(&head) {
        if let Some(branch) = text.strip_prefix("ref: ") {
            watch.push(git_dir.join(branch.trim()));
        }
    }
    for path in watch.into_iter().filter(|p| p.is_file()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}
