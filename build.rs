//! Build script of the `ocellus` package: finds out whether the Python peers of the
//! integration tests (`tests/python/requirements.txt`: aniposelib, OpenCV, pymavlink,
//! iceoryx2, c3d, motioncapture, natnet) can be imported, and sets the `python_peers` cfg if so. Without them
//! the peer tests are `#[ignore]`d with the reason, so a plain `cargo test --workspace`
//! reports them as ignored instead of counting them as passed. With
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1` (CI) they always run, and a missing peer fails them.
//!
//! Runs again when the interpreter (`OCELLUS_PYTHON`) or the requirements change, or when
//! its site-packages directory changes (a `pip install`).

use std::process::Command;

/// What the peer tests import, all of it.
const IMPORTS: &str =
    "import aniposelib, cv2, pymavlink, iceoryx2, c3d, numpy, toml, motioncapture, natnet";

fn main() {
    println!("cargo::rustc-check-cfg=cfg(python_peers)");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-changed=tests/python/requirements.txt");
    println!("cargo::rerun-if-env-changed=OCELLUS_PYTHON");
    println!("cargo::rerun-if-env-changed=OCELLUS_REQUIRE_PYTHON_PEERS");
    let python = std::env::var("OCELLUS_PYTHON").unwrap_or_else(|_| "python3".into());
    // Where `pip install` puts packages: the interpreter's site-packages and the user's.
    let dirs = Command::new(&python)
        .args([
            "-c",
            "import site, sysconfig; print(sysconfig.get_paths()['purelib']); \
             print(site.getusersitepackages())",
        ])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .unwrap_or_default();
    for dir in dirs.lines().map(str::trim) {
        if std::path::Path::new(dir).is_dir() {
            println!("cargo::rerun-if-changed={dir}");
        }
    }
    let required = std::env::var("OCELLUS_REQUIRE_PYTHON_PEERS").as_deref() == Ok("1");
    let present = Command::new(&python)
        .args(["-c", IMPORTS])
        .output()
        .is_ok_and(|o| o.status.success());
    if required || present {
        println!("cargo::rustc-cfg=python_peers");
    }
}
