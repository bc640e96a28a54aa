//! One master per interface: a lock file per CAN interface, held by every morphd command
//! that talks to the drives as the master (`run`, `commission`, `sdo`, `nmt`, `bench`).
//! An EPOS2 has one SDO server channel, so a second master on the same bus takes the
//! first one's replies for its own. The lock is an advisory `flock` on
//! `DIR/morphd-IFACE.lock`, DIR being `$MORPHD_LOCK_DIR`, else `/run/morphd` when it exists
//! (the service's `RuntimeDirectory=`, so an engineer's `morphd sdo` in a shell finds the
//! running service's lock), else `$XDG_RUNTIME_DIR`, else the temporary directory; it goes
//! with the process, however that ends. The file names the holder (pid and command) for
//! the refusal message.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// A held interface lock; dropping it releases the interface.
#[derive(Debug)]
pub struct InterfaceLock {
    _file: File,
    pub path: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error(
        "CAN interface {iface} is in use by another morphd ({holder}; lock {path}): an EPOS2 has one SDO \
         server channel, so two masters would take each other's replies. Stop that process, or pass --force \
         if you know the other side sends no SDO requests"
    )]
    Held { iface: String, holder: String, path: String },
    #[error("cannot create the interface lock {path}: {cause}")]
    Io { path: String, cause: std::io::Error },
}

/// The service's lock folder (`RuntimeDirectory=morphd`, mode 1777, in
/// packaging/morphd.service): every morphd on the host looks there first.
pub const SYSTEM_LOCK_DIR: &str = "/run/morphd";

/// Where the locks are: `$MORPHD_LOCK_DIR`, else `/run/morphd` if it exists, else
/// `$XDG_RUNTIME_DIR`, else the temporary directory.
pub fn lock_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("MORPHD_LOCK_DIR") {
        return PathBuf::from(d);
    }
    if Path::new(SYSTEM_LOCK_DIR).is_dir() {
        return PathBuf::from(SYSTEM_LOCK_DIR);
    }
    std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from).unwrap_or_else(std::env::temp_dir)
}

/// Takes `iface` for `command`, in `lock_dir()`.
pub fn acquire(iface: &str, command: &str, force: bool) -> Result<Option<InterfaceLock>, LockError> {
    acquire_in(&lock_dir(), iface, command, force)
}

/// Takes `iface` for `command` with its lock file in `dir`. With `force`, a held lock is
/// not waited for: the caller goes on without one (`Ok(None)`), as the expert asked.
pub fn acquire_in(dir: &Path, iface: &str, command: &str, force: bool) -> Result<Option<InterfaceLock>, LockError> {
    let path = dir.join(format!("morphd-{iface}.lock"));
    let io = |cause| LockError::Io { path: path.display().to_string(), cause };
    // Another user's lock file (the service's, say) is not ours to write, but a lock
    // taken on it read-only is the same lock.
    let (mut file, writable) = match OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path)
    {
        Ok(f) => (f, true),
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied && path.exists() => {
            (OpenOptions::new().read(true).open(&path).map_err(io)?, false)
        }
        Err(e) => return Err(io(e)),
    };
    match file.try_lock() {
        Ok(()) => {
            if writable {
                file.set_len(0).map_err(io)?;
                file.rewind().map_err(io)?;
                writeln!(file, "pid {}: morphd {command}", std::process::id()).map_err(io)?;
            }
            Ok(Some(InterfaceLock { _file: file, path }))
        }
        Err(TryLockError::WouldBlock) if force => {
            tracing::warn!("--force: {iface} is held by another morphd ({}), going ahead", holder(&mut file));
            Ok(None)
        }
        Err(TryLockError::WouldBlock) => Err(LockError::Held {
            iface: iface.to_string(),
            holder: holder(&mut file),
            path: path.display().to_string(),
        }),
        Err(TryLockError::Error(e)) => Err(io(e)),
    }
}

fn holder(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    match text.trim() {
        "" => "holder unknown".to_string(),
        t => t.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_master_is_refused_naming_the_first_and_force_goes_ahead() {
        let dir = tempfile::tempdir().unwrap();
        // The directory as a parameter: the test leaves the process environment alone.
        let acquire = |iface, command, force| acquire_in(dir.path(), iface, command, force);
        let first = acquire("vcan9", "run", false).unwrap().expect("free");
        assert_eq!(first.path, dir.path().join("morphd-vcan9.lock"));
        let err = acquire("vcan9", "sdo", false).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("vcan9 is in use by another morphd"), "{text}");
        assert!(text.contains(&format!("pid {}: morphd run", std::process::id())), "{text}");
        assert!(text.contains("--force"), "{text}");
        assert!(acquire("vcan9", "sdo", true).unwrap().is_none(), "forced: no lock, but no refusal");
        // Another interface is another lock; the first is free again once dropped.
        assert!(acquire("vcan8", "sdo", false).unwrap().is_some());
        drop(first);
        assert!(acquire("vcan9", "sdo", false).unwrap().is_some());
    }
}
