//! A service description left "in creation" by a killed creator (iceoryx2 0.10 writes
//! `<root>/services/<prefix><hash>.service` as 0600 and makes it 0400 once the service
//! exists): every later open or create of that service fails with "hangs in creation"
//! until `remove_stale_service_creations` removes it. Reproduced with iceoryx2 itself: the
//! description of a real service, written back as a killed creator leaves it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::os::unix::fs::PermissionsExt;
use std::time::Duration;

use iceoryx2::prelude::*;
use ocellus_capture::transport::{config_with_prefix, remove_stale_service_creations};

fn service_files(dir: &std::path::Path, prefix: &str) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| {
                    let n = p.file_name().unwrap().to_string_lossy();
                    n.starts_with(prefix) && n.ends_with(".service")
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn a_description_left_in_creation_is_removed_and_the_service_can_be_made_again() {
    let prefix = format!("ocellus_stale_{}_", std::process::id());
    let config = config_with_prefix(&prefix).unwrap();
    let dir = std::path::PathBuf::from(config.global.service_dir().to_string());
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .unwrap();
    let name: ServiceName = "ocellus/stale/test".try_into().unwrap();
    let open = || {
        node.service_builder(&name)
            .publish_subscribe::<u64>()
            .open_or_create()
    };

    // A real service's description, then the service gone (its files removed).
    let (path, content) = {
        let _service = open().unwrap();
        let files = service_files(&dir, &prefix);
        assert_eq!(files.len(), 1, "{files:?}");
        let mode = std::fs::metadata(&files[0]).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o400, "a finished description is read-only");
        (files[0].clone(), std::fs::read(&files[0]).unwrap())
    };
    assert!(service_files(&dir, &prefix).is_empty());

    // What a creator killed between writing and finishing it leaves.
    std::fs::write(&path, &content).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    let e = open().map(|_| ()).unwrap_err();
    assert!(format!("{e:?}").contains("HangsInCreation"), "{e:?}");

    // A finished description of another service is left alone, and a young unfinished
    // one is not taken for a dead creator's.
    let other = dir.join(format!(
        "{prefix}0000000000000000000000000000000000000000.service"
    ));
    std::fs::write(&other, b"x").unwrap();
    std::fs::set_permissions(&other, std::fs::Permissions::from_mode(0o400)).unwrap();
    assert_eq!(
        remove_stale_service_creations(&config, Duration::from_secs(3600)),
        0
    );
    assert!(path.exists());

    assert_eq!(remove_stale_service_creations(&config, Duration::ZERO), 1);
    assert!(!path.exists() && other.exists());
    // The service can be made again.
    drop(open().unwrap());
    std::fs::set_permissions(&other, std::fs::Permissions::from_mode(0o600)).unwrap();
    std::fs::remove_file(&other).unwrap();

    // The node gone, only the domain's node counter is left (iceoryx2 0.10 leaves it to
    // whoever knows the domain is idle, as the engine's launcher does): remove it, so
    // that nothing of the test outlives it.
    drop(node);
    let left = || -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&prefix))
            .collect()
    };
    for n in left() {
        assert!(n.ends_with(".global_mgmt"), "{n} left by the dropped node");
        std::fs::remove_file(std::path::Path::new("/dev/shm").join(n)).unwrap();
    }
    assert!(left().is_empty());
}
