//! The MAVLink 2 signing key of `usv sitl` / `usv run`, and the start-up
//! rule for unsigned links.
//!
//! Where the key comes from, first found wins:
//! 1. `--signing-key FILE`, else `[links] signing_key = "FILE"`: FILE holds a
//!    passphrase (surrounding whitespace, e.g. the newline `echo` writes, is
//!    ignored); the key is its SHA-256, as MAVProxy's `signing setup
//!    PASSPHRASE` and QGroundControl derive it, so the same passphrase
//!    typed there signs the ground station's side.
//! 2. [`STORED_KEY_FILE`] next to the parameter file: the last key a ground
//!    station set with SETUP_SIGNING (64 hex digits, mode 0600, written
//!    atomically), so it survives a restart as in ArduPilot.
//!
//! With a key, every ground-station link is signed (loopback too: a user who
//! gives a key expects an unsigned ARM to be refused everywhere). Without
//! one, only loopback endpoints may be opened: a non-loopback one is refused
//! at start (exit 2), as the REST API refuses a non-loopback bind without a
//! token. A serial port counts as non-loopback (a telemetry radio is an
//! over-the-air link, and a port cannot tell a radio from a cable), except a
//! pseudo-terminal (/dev/pts/N), which only this machine can reach.

use std::io::Write;
use std::path::{Path, PathBuf};

use mavlink_bridge::link::Endpoint;
use mavlink_bridge::signing::{SecretKey, key_from_passphrase};

use crate::config::UsvConfig;
use crate::sim::CliError;

/// File name, next to the parameter file, of the key set by SETUP_SIGNING.
pub const STORED_KEY_FILE: &str = "mavlink-signing.key";

/// A resolved key and where it came from (for the start-up line).
#[derive(Clone, Debug)]
pub struct SigningKey {
    /// The 32-byte key.
    pub key: SecretKey,
    /// Human-readable origin, e.g. `--signing-key /etc/usv/passphrase`.
    pub source: String,
}

/// The key of a passphrase file (`what` names the flag or key in errors).
pub fn from_passphrase_file(path: &Path, what: &str) -> Result<SecretKey, CliError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        CliError::Usage(format!(
            "{what} {}: cannot read the passphrase file: {e}",
            path.display()
        ))
    })?;
    let pass = text.trim();
    if pass.is_empty() {
        return Err(CliError::Usage(format!(
            "{what} {}: the file is empty; write a passphrase into it (the one given to MAVProxy's `signing setup`)",
            path.display()
        )));
    }
    warn_if_readable_by_others(path);
    Ok(key_from_passphrase(pass))
}

#[cfg(unix)]
fn warn_if_readable_by_others(path: &Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Ok(m) = std::fs::metadata(path)
        && m.permissions().mode() & 0o077 != 0
    {
        tracing::warn!(
            file = %path.display(),
            "the signing passphrase file is readable by other users; chmod 600 it"
        );
    }
}

#[cfg(not(unix))]
fn warn_if_readable_by_others(_path: &Path) {}

/// Path of the stored key in `data_dir` (the parameter file's folder).
pub fn stored_path(data_dir: &Path) -> PathBuf {
    data_dir.join(STORED_KEY_FILE)
}

/// The key stored by an earlier SETUP_SIGNING, if any.
pub fn load_stored(data_dir: &Path) -> Result<Option<SecretKey>, CliError> {
    let path = stored_path(data_dir);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(CliError::Io(format!("{}: {e}", path.display()))),
    };
    parse_hex_key(text.trim()).map(Some).ok_or_else(|| {
        CliError::Config(format!(
            "{}: not a signing key (64 hex digits); delete it or give --signing-key FILE",
            path.display()
        ))
    })
}

fn parse_hex_key(s: &str) -> Option<SecretKey> {
    if s.len() != 64 || !s.is_ascii() {
        return None;
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(k)
}

/// Stores `key` in `data_dir` atomically (temporary file with mode 0600,
/// fsync, rename, fsync of the folder), as the parameter file is saved.
pub fn store(data_dir: &Path, key: &SecretKey) -> std::io::Result<()> {
    let path = stored_path(data_dir);
    let tmp = data_dir.join(format!(".{STORED_KEY_FILE}.tmp-{}", std::process::id()));
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    {
        let mut o = std::fs::OpenOptions::new();
        o.write(true).create(true).truncate(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut o, 0o600);
        let mut f = o.open(&tmp)?;
        f.write_all(format!("{hex}\n").as_bytes())?;
        f.sync_all()?;
    }
    if let Err(e) = std::fs::rename(&tmp, &path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Ok(d) = std::fs::File::open(data_dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The session's key: `--signing-key`, else `[links] signing_key`, else the
/// stored one; `None` when there is none.
pub fn resolve(
    cli: Option<&Path>,
    cfg: &UsvConfig,
    data_dir: &Path,
) -> Result<Option<SigningKey>, CliError> {
    let given = match (cli, cfg.links.signing_key.as_deref()) {
        (Some(p), _) => Some((p, "--signing-key")),
        (None, Some(p)) => Some((p, "[links] signing_key")),
        (None, None) => None,
    };
    let stored = load_stored(data_dir)?;
    if let Some((path, what)) = given {
        let key = from_passphrase_file(path, what)?;
        if stored.is_some_and(|s| s != key) {
            tracing::warn!(
                file = %stored_path(data_dir).display(),
                "a key set by SETUP_SIGNING is stored but {what} is given and wins; delete the stored key to silence this"
            );
        }
        return Ok(Some(SigningKey {
            key,
            source: format!("{what} {}", path.display()),
        }));
    }
    Ok(stored.map(|key| SigningKey {
        key,
        source: format!(
            "key stored by SETUP_SIGNING in {}",
            stored_path(data_dir).display()
        ),
    }))
}

/// Parses every endpoint (a bad one is a usage error, key or not, before
/// anything starts) and refuses, with what to do, the first one that is
/// not loopback (for a serial port: not a pseudo-terminal) when there is no
/// signing key (exit 2).
pub fn refuse_unsigned(endpoints: &[String], key: Option<&SigningKey>) -> Result<(), CliError> {
    let eps = endpoints
        .iter()
        .map(|s| {
            s.parse::<Endpoint>()
                .map_err(|e| CliError::Usage(format!("--gcs: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    if key.is_some() {
        return Ok(());
    }
    const HOW: &str = "give --signing-key FILE (a file holding a passphrase; the ground station uses \
                       the same one, e.g. MAVProxy `signing setup PASSPHRASE`), or set [links] signing_key in --config";
    for ep in &eps {
        mavlink_bridge::link::refuse_unsigned_exposure(ep).map_err(|e| match e {
            mavlink_bridge::BridgeError::Unsigned { endpoint, addr } => CliError::Usage(format!(
                "--gcs {endpoint}: refusing an unsigned ground-station link on non-loopback address {addr} \
                 (anyone on the network could command the vehicle): {HOW}, or use 127.0.0.1"
            )),
            mavlink_bridge::BridgeError::UnsignedSerial { endpoint, path } => {
                CliError::Usage(format!(
                    "--gcs {endpoint}: refusing an unsigned ground-station link on serial device {path} \
                     (a telemetry radio is an over-the-air link: any radio on its frequency and net id could \
                     command the vehicle): {HOW}; only a pseudo-terminal (/dev/pts/N) needs no key"
                ))
            }
            other => CliError::Usage(format!("--gcs: {other}")),
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passphrase_file_gives_mavproxys_key_and_ignores_the_newline() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("pass");
        std::fs::write(&p, "usv-secret\n").unwrap();
        let k = from_passphrase_file(&p, "--signing-key").unwrap();
        // hashlib.sha256(b"usv-secret"), what MAVProxy's `signing setup usv-secret` sends.
        assert_eq!(
            parse_hex_key("2febcb1663b18462a56e92680ad4acbebb8ea1f94f11721acf8f23f238928d29"),
            Some(k)
        );
    }

    #[test]
    fn empty_or_missing_passphrase_file_is_a_usage_error() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("pass");
        std::fs::write(&p, " \n").unwrap();
        let e = from_passphrase_file(&p, "--signing-key").unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("empty"), "{e}");
        let e = from_passphrase_file(&d.path().join("none"), "--signing-key").unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("none"), "{e}");
    }

    #[test]
    fn stored_key_round_trips_with_mode_0600_and_the_flag_wins() {
        let d = tempfile::tempdir().unwrap();
        assert!(load_stored(d.path()).unwrap().is_none());
        let k = [0xA5u8; 32];
        store(d.path(), &k).unwrap();
        assert_eq!(load_stored(d.path()).unwrap(), Some(k));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(stored_path(d.path()))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let cfg = UsvConfig::default();
        let r = resolve(None, &cfg, d.path()).unwrap().unwrap();
        assert_eq!(r.key, k);
        let p = d.path().join("pass");
        std::fs::write(&p, "other").unwrap();
        let r = resolve(Some(&p), &cfg, d.path()).unwrap().unwrap();
        assert_eq!(r.key, key_from_passphrase("other"));
        // Nothing but the key file is left (no temporary file).
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[test]
    fn non_loopback_without_key_is_refused_with_what_to_do() {
        let eps = vec![
            "udpout:127.0.0.1:14550".to_string(),
            "tcpin:0.0.0.0:5760".to_string(),
        ];
        let e = refuse_unsigned(&eps, None).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let m = e.to_string();
        assert!(
            m.contains("tcpin:0.0.0.0:5760") && m.contains("--signing-key"),
            "{m}"
        );
        let key = SigningKey {
            key: [1; 32],
            source: "test".into(),
        };
        assert!(refuse_unsigned(&eps, Some(&key)).is_ok());
        assert!(refuse_unsigned(&eps[..1], None).is_ok());
    }
}
