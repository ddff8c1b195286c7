//! Generates the typed message codecs from `evsil.dbc` (see `codegen/`).
//! Changing a signal in the DBC is a one-file change: this script reruns and
//! the structs, enums and layout tables follow.

#[path = "codegen/mod.rs"]
mod codegen;

use std::path::PathBuf;

fn main() {
    let dbc_path = PathBuf::from("evsil.dbc");
    println!("cargo:rerun-if-changed=evsil.dbc");
    println!("cargo:rerun-if-changed=codegen/mod.rs");
    let text = match std::fs::read_to_string(&dbc_path) {
        Ok(t) => t,
        Err(e) => fail(&format!("cannot read {}: {e}", dbc_path.display())),
    };
    let code = match codegen::generate(&text) {
        Ok(c) => c,
        Err(e) => fail(&format!("{}: {e}", dbc_path.display())),
    };
    let out = match std::env::var_os("OUT_DIR") {
        Some(d) => PathBuf::from(d).join("messages.rs"),
        None => fail("OUT_DIR is not set (run through cargo)"),
    };
    if let Err(e) = std::fs::write(&out, code) {
        fail(&format!("cannot write {}: {e}", out.display()));
    }
}

fn fail(msg: &str) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1);
}
