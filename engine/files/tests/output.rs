//! The output-file rules against the real file system: whole files only on success, device
//! nodes and FIFOs written in place, planted symlinks replaced not followed.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};

use ocellus_files::{Output, OutputError, Replace, write};

fn leftovers(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".partial-"))
        .collect()
}

#[test]
fn a_file_appears_whole_and_only_on_commit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.csv");
    std::fs::write(&path, "old\n").unwrap();
    let mut out = Output::create(&path, Replace::Yes).unwrap();
    out.write_all(b"new, half").unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "old\n");
    drop(out); // a failure: the previous file stays, no temporary is left
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "old\n");
    assert!(
        leftovers(dir.path()).is_empty(),
        "{:?}",
        leftovers(dir.path())
    );
    write(&path, b"new\n", Replace::Yes).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "new\n");
    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode & 0o600, 0o600);
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn replace_no_refuses_an_existing_file_and_leaves_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tracks.csv");
    std::fs::write(&path, "keep\n").unwrap();
    let e = write(&path, b"x", Replace::No).unwrap_err();
    assert!(matches!(e, OutputError::Exists { .. }), "{e}");
    assert!(e.to_string().contains("tracks.csv"), "{e}");
    // And a file that appears between create and commit is not replaced either.
    let other = dir.path().join("late.csv");
    let out = Output::create(&other, Replace::No).unwrap();
    std::fs::write(&other, "first\n").unwrap();
    assert!(matches!(out.commit(), Err(OutputError::Exists { .. })));
    assert_eq!(std::fs::read_to_string(&other).unwrap(), "first\n");
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn dev_null_stays_a_device() {
    write("/dev/null", b"discarded\n", Replace::Yes).unwrap();
    let t = std::fs::symlink_metadata("/dev/null").unwrap().file_type();
    assert!(t.is_char_device(), "/dev/null was replaced");
}

#[test]
fn a_fifo_is_written_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe");
    let status = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(status.success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    write(&fifo, b"through the pipe\n", Replace::Yes).unwrap();
    assert_eq!(reader.join().unwrap(), "through the pipe\n");
    assert!(
        std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo()
    );
}

#[test]
fn a_planted_symlink_is_replaced_not_followed() {
    let dir = tempfile::tempdir().unwrap();
    let victim = dir.path().join("victim");
    std::fs::write(&victim, "precious\n").unwrap();
    let link = dir.path().join("rig.toml");
    std::os::unix::fs::symlink(&victim, &link).unwrap();
    write(&link, b"generated\n", Replace::Yes).unwrap();
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious\n");
    assert!(
        !std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert_eq!(std::fs::read_to_string(&link).unwrap(), "generated\n");
    // Replace::No treats the link as an existing entry.
    std::os::unix::fs::symlink(&victim, dir.path().join("l2")).unwrap();
    assert!(write(dir.path().join("l2"), b"x", Replace::No).is_err());
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious\n");
}

#[test]
fn directories_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let e = write(dir.path(), b"x", Replace::Yes).unwrap_err();
    assert!(
        matches!(
            e,
            OutputError::NotWritable {
                kind: "directory",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains(&dir.path().display().to_string()));
}

#[test]
fn read_bounded_refuses_endless_and_oversized_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.toml");
    std::fs::write(&small, "a = 1\n").unwrap();
    assert_eq!(ocellus_files::read_bounded(&small, 6).unwrap(), "a = 1\n");
    let e = ocellus_files::read_bounded(&small, 5).unwrap_err();
    assert_eq!(e.kind(), std::io::ErrorKind::FileTooLarge);
    assert!(e.to_string().contains("longer than 5 bytes"), "{e}");
    // /dev/zero never ends: refused after the limit, not read until memory runs out.
    let e = ocellus_files::read_bounded("/dev/zero", 1 << 20).unwrap_err();
    assert!(e.to_string().contains("longer than 1 MiB"), "{e}");
}

#[test]
fn excerpt_cuts_long_values_line_by_line() {
    assert_eq!(ocellus_files::excerpt("short", 10), "short");
    let long = "x".repeat(30_000_000);
    let cut = ocellus_files::excerpt(&format!("line 1\n{long}\nend"), 8);
    assert_eq!(cut, "line 1\nxxxxxxxx… (30000000 bytes)\nend");
    // Cuts fall on character boundaries.
    assert_eq!(ocellus_files::excerpt("ééé", 2), "éé… (6 bytes)");
}
