//! The check that the iceoryx2 registry a client joins belongs to someone it may trust.
//!
//! iceoryx2 finds services through files under its root path (`/tmp/iceoryx2/` by
//! default): the root, its service directory and its node directory. Whoever owns those
//! directories, or may write to them, can plant service records and shared-memory
//! segments that a client would open and believe: fake estimates, and so a protection
//! that never derates. The daemon refuses such a registry at start; the client refuses
//! it in [`crate::Client::connect`] with `ClientError::UnsafeRegistry` (made from this
//! module's [`RegistryRefusal`]), so that a protection program started before (or
//! without) the daemon is not fooled either. This module knows nothing of the client.
//!
//! Trusted owners are this process's effective user and root. A directory that does not
//! exist yet is fine: iceoryx2 creates it with owner-only modes for this user. The check
//! runs once per connect and allocates only to report a refusal; it never runs on the
//! receive path.

use iceoryx2::config::Config;
use std::os::unix::fs::MetadataExt;

/// What makes a registry directory untrustworthy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegistryProblem {
    /// Owned by a user that is neither this process's effective user nor root.
    ForeignOwner {
        /// This process's effective uid.
        euid: u32,
    },
    /// Group or others may write to it (mode bits 0o022).
    WritableByOthers,
    /// Its metadata cannot be read (other than "does not exist" or "permission
    /// denied"), so it cannot be vouched for.
    Unreadable,
    /// This user may not look into it: the registry of another user (the daemon's,
    /// 0750), which iceoryx2 would refuse anyway. Not a planted registry but a
    /// permission problem; the client reports it as `ClientError::Permission`.
    PermissionDenied,
}

impl std::fmt::Display for RegistryProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RegistryProblem::ForeignOwner { euid } => write!(
                f,
                "belongs to another user than this one (uid {euid}) or root"
            ),
            RegistryProblem::WritableByOthers => {
                f.write_str("may be written by users other than its owner")
            }
            RegistryProblem::Unreadable => f.write_str("cannot be inspected"),
            RegistryProblem::PermissionDenied => f.write_str("may not be read by this user"),
        }
    }
}

/// A registry directory refused by [`check_registry`]: `uid` and `mode` are what was
/// found (`None` when the directory could not be inspected, then `detail` says why).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RegistryRefusal {
    pub dir: String,
    pub uid: Option<u32>,
    pub mode: Option<u32>,
    pub problem: RegistryProblem,
    pub detail: String,
}

impl std::fmt::Display for RegistryRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let found = match (self.uid, self.mode) {
            (Some(uid), Some(mode)) => format!("owner uid {uid}, mode {mode:o}"),
            _ => self.detail.clone(),
        };
        write!(
            f,
            "refusing the iceoryx2 directory {} ({found}): it {}, so someone else could plant \
             fake pmtemp services (fake estimates for protection); {}",
            self.dir,
            self.problem,
            remedy(&self.problem, &self.dir)
        )
    }
}

/// What to do about `problem` at `dir`, for the error message.
fn remedy(problem: &RegistryProblem, dir: &str) -> String {
    match problem {
        RegistryProblem::ForeignOwner { .. } => format!(
            "if its owner is the daemon's user, run this program as that user (iceoryx2 \
             gives no access to other users anyway); otherwise remove {dir} (after checking \
             who created it), or create it for the pmtemp user before anything runs (the \
             daemon's deploy/pmtemp.tmpfiles does), or point both daemon and client at \
             another iceoryx2 config"
        ),
        RegistryProblem::WritableByOthers => format!(
            "make it writable by its owner only: `chmod 0750 {dir}` (deploy/pmtemp.tmpfiles \
             creates it so)"
        ),
        RegistryProblem::Unreadable | RegistryProblem::PermissionDenied => format!(
            "make {dir} and its parents searchable by this user, or run as the daemon's user"
        ),
    }
}

/// Effective uid of this process.
fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Refuses an iceoryx2 registry (root, service and node directory of `config`) that a
/// user other than this one or root owns or may write to.
pub fn check_registry(config: &Config) -> Result<(), RegistryRefusal> {
    let global = &config.global;
    let euid = effective_uid();
    for dir in [*global.root_path(), global.service_dir(), global.node_dir()] {
        check_dir(dir.as_str(), euid)?;
    }
    Ok(())
}

fn check_dir(dir: &str, euid: u32) -> Result<(), RegistryRefusal> {
    // Follows a symlink on purpose: what matters is who controls the directory iceoryx2
    // will really use, and a link planted by another user then points at that user's
    // directory, which is refused.
    let meta = match std::fs::metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(RegistryRefusal {
                dir: dir.to_string(),
                uid: None,
                mode: None,
                problem: if e.kind() == std::io::ErrorKind::PermissionDenied {
                    RegistryProblem::PermissionDenied
                } else {
                    RegistryProblem::Unreadable
                },
                detail: e.to_string(),
            });
        }
    };
    let (uid, mode) = (meta.uid(), meta.mode() & 0o7777);
    let problem = if uid != euid && uid != 0 {
        RegistryProblem::ForeignOwner { euid }
    } else if mode & 0o022 != 0 {
        RegistryProblem::WritableByOthers
    } else {
        return Ok(());
    };
    Err(RegistryRefusal {
        dir: dir.to_string(),
        uid: Some(uid),
        mode: Some(mode),
        problem,
        detail: String::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn temp_dir(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "pmtemp-client-registry-unit-{tag}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn missing_directory_is_accepted() {
        let base = temp_dir("missing");
        let dir = base.join("not-there");
        assert_eq!(check_dir(dir.to_str().unwrap(), effective_uid()), Ok(()));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn own_owner_only_directory_is_accepted_and_group_writable_refused() {
        let dir = temp_dir("modes");
        let path = dir.to_str().unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o750)).unwrap();
        assert_eq!(check_dir(path, effective_uid()), Ok(()));
        for mode in [0o770, 0o757, 0o1777] {
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(mode)).unwrap();
            let err = check_dir(path, effective_uid()).unwrap_err();
            let RegistryRefusal {
                problem,
                mode: found,
                ..
            } = &err;
            assert_eq!(*problem, RegistryProblem::WritableByOthers);
            assert_eq!(*found, Some(mode));
            let msg = err.to_string();
            assert!(
                msg.contains(path) && msg.contains(&format!("{mode:o}")),
                "{msg}"
            );
            assert!(msg.contains("chmod 0750"), "{msg}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn directory_of_another_user_is_refused() {
        let dir = temp_dir("owner");
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).unwrap();
        let path = dir.to_str().unwrap();
        let euid = effective_uid();
        if euid == 0 {
            // Root may hand the directory to another user, which is the real attack.
            std::os::unix::fs::chown(&dir, Some(4242), None).unwrap();
        }
        let owner = std::fs::metadata(&dir).unwrap().uid();
        // Without root, the same situation seen from a process with another euid.
        let viewer = if owner == euid {
            euid.wrapping_add(4242)
        } else {
            euid
        };
        let err = check_dir(path, viewer).unwrap_err();
        assert!(
            matches!(
                err,
                RegistryRefusal {
                    problem: RegistryProblem::ForeignOwner { euid: e },
                    uid: Some(u),
                    ..
                } if e == viewer && u == owner
            ),
            "{err:?}"
        );
        assert!(err.to_string().contains(&format!("uid {owner}")), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn root_owned_directory_is_trusted() {
        // `/` is root's and not writable by others on any sane system.
        let root = std::fs::metadata("/").unwrap();
        if root.uid() == 0 && root.mode() & 0o022 == 0 {
            assert_eq!(check_dir("/", effective_uid().wrapping_add(1)), Ok(()));
        }
    }
}
