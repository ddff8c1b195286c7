//! Puts the commit evsil was built from into its version (`EVSIL_BUILD`,
//! printed by `evsil --version`), so that a Ray sweep can tell a worker
//! running another build from its own (sweep/src/ray.rs). Outside a git
//! checkout (a source archive) the version is the crate's alone.

use std::path::Path;
use std::process::Command;

fn main() {
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    let root = std::env::var_os("CARGO_MANIFEST_DIR").map(|d| Path::new(&d).join(".."));
    println!("cargo:rerun-if-changed=build.rs");
    let commit = root.as_deref().and_then(|root| {
        watch_head(&root.join(".git"));
        let out =
            Command::new("git").args(["rev-parse", "--short=12", "HEAD"]).current_dir(root).output().ok()?;
        let commit = String::from_utf8(out.stdout).ok()?.trim().to_string();
        (out.status.success() && !commit.is_empty()).then_some(commit)
    });
    let build = match commit {
        Some(c) => format!("{version} (git {c})"),
        None => version,
    };
    println!("cargo:rustc-env=EVSIL_BUILD={build}");
}

/// Reruns this script when HEAD moves: HEAD itself, the branch it names,
/// packed refs. Only files that exist (Cargo reruns on every build for a
/// missing one).
fn watch_head(git_dir: &Path) {
    let head = git_dir.join("HEAD");
    let mut watch = vec![head.clone(), git_dir.join("packed-refs")];
    if let Ok(text) = std::fs::read_to_string(&head) {
        if let Some(branch) = text.strip_prefix("ref: ") {
            watch.push(git_dir.join(branch.trim()));
        }
    }
    for path in watch.into_iter().filter(|p| p.is_file()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}
