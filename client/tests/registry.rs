//! `Client::connect` refuses an iceoryx2 registry that someone else could write to: each
//! test points the client at an iceoryx2 config of its own whose root lies in a fresh
//! temporary directory, spoils one registry directory, and restores it.

use pmtemp_client::{Client, ClientConfig, ClientError, RegistryProblem};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

/// A temporary iceoryx2 root with its config file; removed on drop.
struct Registry {
    base: PathBuf,
    root: PathBuf,
    config_file: PathBuf,
}

impl Registry {
    fn new(tag: &str) -> Registry {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let base = std::env::temp_dir().join(format!(
            "pmtemp-client-registry-{tag}-{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let root = base.join("iox2");
        let config_file = base.join("iceoryx2.toml");
        std::fs::write(
            &config_file,
            format!("[global]\nroot-path = \"{}/\"\n", root.display()),
        )
        .unwrap();
        Registry {
            base,
            root,
            config_file,
        }
    }

    /// Creates `dir` (the root, or a directory inside it) with `mode`.
    fn make(&self, dir: &Path, mode: u32) {
        std::fs::create_dir_all(dir).unwrap();
        chmod(dir, mode);
    }

    fn config(&self) -> ClientConfig {
        ClientConfig {
            namespace: format!("pmtemp-test-registry-{}", std::process::id()),
            max_age: Duration::from_millis(100),
            retry_interval: Duration::from_millis(20),
            iceoryx2_config_file: Some(self.config_file.clone()),
            ..ClientConfig::default()
        }
    }
}

impl Drop for Registry {
    fn drop(&mut self) {
        // Restore owner-only modes first so that removal cannot fail on them.
        for dir in [
            self.root.join("services"),
            self.root.join("nodes"),
            self.root.clone(),
        ] {
            if dir.exists() {
                chmod(&dir, 0o700);
            }
        }
        let _ = std::fs::remove_dir_all(&self.base);
    }
}

fn chmod(dir: &Path, mode: u32) {
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(mode)).unwrap();
}

/// The refusal for `dir`, with what was found there.
fn expect_refused(
    reg: &Registry,
    dir: &Path,
) -> (Option<u32>, Option<u32>, RegistryProblem, String) {
    match Client::connect(0, &reg.config()) {
        Err(e @ ClientError::UnsafeRegistry { .. }) => {
            let msg = e.to_string();
            eprintln!("refused as expected: {msg}");
            let ClientError::UnsafeRegistry {
                dir: found_dir,
                uid,
                mode,
                problem,
                ..
            } = e
            else {
                unreachable!()
            };
            assert_eq!(
                found_dir.trim_end_matches('/'),
                dir.to_str().unwrap(),
                "{msg}"
            );
            (uid, mode, problem, msg)
        }
        Err(e) => panic!("connect refused for another reason: {e}"),
        Ok(_) => panic!(
            "connect accepted the registry with {} spoiled",
            dir.display()
        ),
    }
}

#[test]
fn world_writable_root_is_refused_until_fixed() {
    let reg = Registry::new("root");
    reg.make(&reg.root, 0o777);
    let (uid, mode, problem, msg) = expect_refused(&reg, &reg.root);
    assert_eq!(problem, RegistryProblem::WritableByOthers);
    assert_eq!(mode, Some(0o777));
    assert_eq!(uid, Some(std::fs::metadata(&reg.root).unwrap().uid()));
    assert!(msg.contains("mode 777"), "{msg}");
    assert!(msg.contains("fake"), "{msg}");
    assert!(msg.contains("chmod 0750"), "the fix is named: {msg}");
    // Nothing was written into the planted registry.
    assert!(!reg.root.join("nodes").exists(), "a node was created");

    // Fixed as the message says: accepted.
    chmod(&reg.root, 0o750);
    let client = Client::connect(0, &reg.config()).expect("connect after chmod 0750");
    assert!(!client.is_connected(), "no daemon in this registry");
    drop(client);
}

#[test]
fn writable_service_or_node_directory_is_refused() {
    for (sub, mode) in [("services", 0o777), ("nodes", 0o770)] {
        let reg = Registry::new(sub);
        reg.make(&reg.root, 0o750);
        let dir = reg.root.join(sub);
        reg.make(&dir, mode);
        let (_, found_mode, problem, msg) = expect_refused(&reg, &dir);
        assert_eq!(problem, RegistryProblem::WritableByOthers, "{msg}");
        assert_eq!(found_mode, Some(mode), "{msg}");
        chmod(&dir, 0o750);
        Client::connect(0, &reg.config()).expect("connect after chmod 0750");
    }
}

#[test]
fn registry_of_another_user_is_refused() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        // Only root can hand a directory to another user; the unit tests of
        // `pmtemp_client::registry` cover the comparison without root.
        eprintln!("skipped: needs root to chown a directory to another user");
        return;
    }
    let reg = Registry::new("owner");
    reg.make(&reg.root, 0o750);
    std::os::unix::fs::chown(&reg.root, Some(4242), Some(4242)).unwrap();
    let (uid, _, problem, msg) = expect_refused(&reg, &reg.root);
    assert_eq!(uid, Some(4242));
    assert_eq!(problem, RegistryProblem::ForeignOwner { euid: 0 });
    assert!(msg.contains("uid 4242"), "{msg}");
    // Handed back to root: trusted again.
    std::os::unix::fs::chown(&reg.root, Some(0), Some(0)).unwrap();
    Client::connect(0, &reg.config()).expect("connect to a root-owned registry");
}

#[test]
fn registry_created_by_iceoryx2_itself_is_accepted_again() {
    // The first client creates the directories with iceoryx2's own modes; a second
    // connect must accept what iceoryx2 made.
    let reg = Registry::new("fresh");
    let first = Client::connect(0, &reg.config()).expect("first connect");
    assert!(reg.root.exists(), "iceoryx2 created its root");
    let second = Client::connect(0, &reg.config()).expect("second connect");
    drop((first, second));
}
