//! Named-session checkpoints: everything a session has learned, in one file per name under the
//! daemon's `state_dir`, written atomically and checked on every read.
//!
//! File layout (little-endian), [`HEADER_LEN`] bytes of header then the payload:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `RSCACKPT` |
//! | 8 | 4 | format version ([`FORMAT_VERSION`]) |
//! | 12 | 4 | reserved, 0 |
//! | 16 | 8 | payload length in bytes |
//! | 24 | 4 | CRC-32 (IEEE) of the payload |
//! | 28 | 4 | reserved, 0 |
//! | 32 | … | payload: postcard of [`Checkpoint`] |
//!
//! A save writes `<name>.ckpt.tmp`, fsyncs it, moves a good `<name>.ckpt` to `<name>.ckpt.prev`,
//! renames the temp file into place and fsyncs the directory: a crash at any point leaves
//! either the new file or the previous good one. A read refuses a foreign, torn, truncated or
//! corrupted file with a typed error and falls back to `<name>.ckpt.prev`.
//!
//! A save that fails (a full disk, a read-only file system, a file-size limit) removes its
//! temp file, so a full disk is not left fuller, and touches neither good file. It then leaves
//! `<name>.ckpt.failed` (one line: when, and the OS error) if the directory still takes one, so
//! `rsca sessions ls` can say that the newest checkpoint on disk is older than the session; the
//! next save that succeeds removes it. A read-only directory takes no marker, so
//! [`Store::writable`] is how a reader tells that case.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use rsca_core::agent::AgentState;
use rsca_ipc::SessionSpec;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use tracing::warn;

/// First bytes of every checkpoint file.
pub const MAGIC: [u8; 8] = *b"RSCACKPT";
/// Layout version of the file (header and payload schema). postcard is not self-describing, so
/// any change of [`Checkpoint`]'s fields (here or in the rsca-core and rsca-ipc types it holds)
/// needs a new number: an old file must be refused by its header, not misread. History: 1 first
/// release; 2 the ensemble's nominal reference (calibration) and the agent's `last_signal`,
/// `last_surprise`, `transition_ready` and `prev_signal_obs`, and the gate's `signal`,
/// `calibration` and `quantile` in the spec; 3 the agent's distillation in progress
/// (`AgentState::distill`, rsca-core's `Dagger`) and the `distill` L-layer in the spec (a
/// distilled L-layer is the agent's `policy`, so a resumed session does not distil again),
/// and the ONNX L-layer (the spec's `l_layer` variant 3 and rsca-core's `LPolicy::External`,
/// stored as its path, size and content hash, bound to the file loaded at resume); 4 the
/// project planner (the spec's `CemConfig` gains `policy_prior`, `prior_noise`, `tail`,
/// `keep_elites`, `act`, `max_iterations`; the planner's warm start its carried elites), the
/// tasks `cartpole_paper` and `hopper_paper`, and the agent's learning-rate clock
/// (`AgentState::lr_epoch`); 5 the learned task's termination head (a learned-reward ensemble's
/// members have two outputs after Δs, `rsca_core::ensemble::LEARNED_OUTPUTS`); 6 the sequential
/// test (the reference's `cusum`, the agent's `AgentState::cusum`, the gate's `signal =
/// "cusum"`); 7 the gate's `episode_probe` in the spec.
pub const FORMAT_VERSION: u32 = 7;
/// Header bytes before the payload.
pub const HEADER_LEN: usize = 32;
/// Largest payload a reader accepts (a replay buffer of 1,000,000 transitions fits).
pub const MAX_PAYLOAD_BYTES: u64 = 1 << 30;

/// One named session's checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The session name (also the file name).
    pub name: String,
    /// The spec the session was opened with.
    pub spec: SessionSpec,
    /// Wall-clock time of the save, ms since the Unix epoch.
    pub saved_unix_ms: u64,
    /// The agent.
    pub state: AgentState,
}

impl Checkpoint {
    /// A checkpoint stamped with the current time.
    pub fn now(name: &str, spec: &SessionSpec, state: AgentState) -> Self {
        let saved_unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        Checkpoint {
            name: name.to_string(),
            spec: spec.clone(),
            saved_unix_ms,
            state,
        }
    }
}

/// Why a checkpoint could not be written or read.
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// The file system failed.
    #[error("{path}: {source}")]
    Io {
        /// the file or directory
        path: PathBuf,
        /// what failed
        source: io::Error,
    },
    /// No checkpoint of that name.
    #[error("no checkpoint named {0:?}")]
    NotFound(String),
    /// Not a checkpoint file (wrong magic).
    #[error("{0}: not an rsca checkpoint (bad magic)")]
    Foreign(PathBuf),
    /// A checkpoint of another format version.
    #[error("{path}: checkpoint format {found}, this build reads {FORMAT_VERSION}")]
    Version {
        /// the file
        path: PathBuf,
        /// the version it declares
        found: u32,
    },
    /// Shorter or longer than its header says (a torn or truncated write).
    #[error("{path}: truncated or torn: header says {expected} payload bytes, found {found}")]
    Truncated {
        /// the file
        path: PathBuf,
        /// payload bytes the header declares
        expected: u64,
        /// payload bytes present
        found: u64,
    },
    /// The payload's checksum does not match (corrupted on disk).
    #[error("{0}: checksum mismatch (corrupted)")]
    Checksum(PathBuf),
    /// The payload does not decode or its parts are inconsistent.
    #[error("{path}: {why}")]
    Invalid {
        /// the file
        path: PathBuf,
        /// what is wrong
        why: String,
    },
    /// A name that cannot be a file name here.
    #[error("invalid checkpoint name {0:?}")]
    Name(String),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Names are session names: `[A-Za-z0-9_.-]`, 1..=64 bytes, not starting with `.`.
pub fn check_name(name: &str) -> Result<(), CheckpointError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(CheckpointError::Name(name.to_string()))
    }
}

/// The file's bytes for `c`.
pub fn encode(c: &Checkpoint) -> Result<Vec<u8>, CheckpointError> {
    let payload = postcard::to_allocvec(c).map_err(|e| CheckpointError::Invalid {
        path: PathBuf::from(&c.name),
        why: format!("encode: {e}"),
    })?;
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(w)
}

/// Checks the header and the checksum; returns the payload. Never panics.
fn verified_payload<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a [u8], CheckpointError> {
    if bytes.len() < HEADER_LEN {
        if bytes.len() >= 8 && bytes[..8] != MAGIC {
            return Err(CheckpointError::Foreign(path.to_path_buf()));
        }
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected: HEADER_LEN as u64,
            found: bytes.len() as u64,
        });
    }
    if bytes[..8] != MAGIC {
        return Err(CheckpointError::Foreign(path.to_path_buf()));
    }
    let version = u32_at(bytes, 8);
    if version != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            path: path.to_path_buf(),
            found: version,
        });
    }
    if u32_at(bytes, 12) != 0 || u32_at(bytes, 28) != 0 {
        return Err(CheckpointError::Invalid {
            path: path.to_path_buf(),
            why: "reserved header bytes are not zero".into(),
        });
    }
    let mut l = [0u8; 8];
    l.copy_from_slice(&bytes[16..24]);
    let len = u64::from_le_bytes(l);
    let found = (bytes.len() - HEADER_LEN) as u64;
    if len > MAX_PAYLOAD_BYTES || len != found {
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected: len,
            found,
        });
    }
    let payload = &bytes[HEADER_LEN..];
    if crc32fast::hash(payload) != u32_at(bytes, 24) {
        return Err(CheckpointError::Checksum(path.to_path_buf()));
    }
    Ok(payload)
}

/// Decodes a file's bytes (`path` only names it in errors). Never panics on any input.
pub fn decode(bytes: &[u8], path: &Path) -> Result<Checkpoint, CheckpointError> {
    let payload = verified_payload(bytes, path)?;
    let c: Checkpoint = postcard::from_bytes(payload).map_err(|e| CheckpointError::Invalid {
        path: path.to_path_buf(),
        why: format!("decode: {e}"),
    })?;
    check_name(&c.name)?;
    c.state
        .replay
        .check()
        .map_err(|e| CheckpointError::Invalid {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
    Ok(c)
}

/// Which file a load used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// `<name>.ckpt`
    Current,
    /// `<name>.ckpt.prev`: the current file was refused.
    Previous,
}

/// One entry of [`Store::list`].
#[derive(Debug)]
pub struct Entry {
    /// The name.
    pub name: String,
    /// Size of the current file in bytes.
    pub bytes: u64,
    /// The checkpoint a load would use and where from, or why none is usable.
    pub status: Result<(Checkpoint, Source), CheckpointError>,
    /// Why the last save of this name failed ([`Store::last_failure`]); `None` after a
    /// save that succeeded.
    pub last_failure: Option<String>,
}

/// The checkpoint files under one state directory.
#[derive(Debug, Clone)]
pub struct Store {
    dir: PathBuf,
}

impl Store {
    /// Opens (creating it if needed) a state directory. It leaves temp files alone: a reader
    /// such as `rsca sessions ls` may look at the directory of a daemon that is writing.
    pub fn open(dir: impl Into<PathBuf>) -> Result<Store, CheckpointError> {
        let dir = dir.into();
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        Ok(Store { dir })
    }

    /// Removes the temp files a crashed writer left; for the daemon that owns the directory,
    /// at its start.
    pub fn remove_temp_files(&self) {
        let Ok(entries) = fs::read_dir(&self.dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.to_string_lossy().ends_with(".ckpt.tmp") {
                let _ = fs::remove_file(&p);
            }
        }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `<dir>/<name>.ckpt`.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.ckpt"))
    }

    fn prev_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.ckpt.prev"))
    }

    fn failed_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.ckpt.failed"))
    }

    /// Whether this process may create files in the directory (`access(2)` with `W_OK`, which
    /// also answers for a read-only mount, where root's permission bits do not).
    pub fn writable(&self) -> bool {
        use std::os::unix::ffi::OsStrExt;
        let Ok(c) = std::ffi::CString::new(self.dir.as_os_str().as_bytes()) else {
            return false;
        };
        // SAFETY: `c` is a valid NUL-terminated path that outlives the call.
        unsafe { libc::access(c.as_ptr(), libc::W_OK) == 0 }
    }

    /// Why `name`'s last save failed, if it did and the marker could be written.
    pub fn last_failure(&self, name: &str) -> Option<String> {
        fs::read_to_string(self.failed_path(name))
            .ok()
            .map(|s| s.trim().to_string())
    }

    /// Writes `c` atomically (see the module doc); returns the file's size. On failure the
    /// temp file is removed and the failure marked (module doc); on success a mark is cleared.
    pub fn save(&self, c: &Checkpoint) -> Result<u64, CheckpointError> {
        check_name(&c.name)?;
        let tmp = self.dir.join(format!("{}.ckpt.tmp", c.name));
        match self.write(c, &tmp) {
            Ok(n) => {
                match fs::remove_file(self.failed_path(&c.name)) {
                    Err(e) if e.kind() != io::ErrorKind::NotFound => {
                        warn!(name = %c.name, error = %e, "could not clear the failed-write mark");
                    }
                    _ => {}
                }
                Ok(n)
            }
            Err(e) => {
                let _ = fs::remove_file(&tmp);
                let at = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map_or(0, |d| d.as_millis());
                // Best effort: a read-only or still-full directory takes no marker.
                let _ = fs::write(self.failed_path(&c.name), format!("{at} {e}\n"));
                Err(e)
            }
        }
    }

    fn write(&self, c: &Checkpoint, tmp: &Path) -> Result<u64, CheckpointError> {
        let bytes = encode(c)?;
        let path = self.path(&c.name);
        {
            let mut f = OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(true)
                .open(tmp)
                .map_err(io_err(tmp))?;
            f.write_all(&bytes).map_err(io_err(tmp))?;
            f.sync_all().map_err(io_err(tmp))?;
        }
        // Keep the current file as the fallback, but only if it is good: a corrupted current
        // file must not push out the last good one.
        if read_verified(&path).is_ok() {
            let prev = self.prev_path(&c.name);
            fs::rename(&path, &prev).map_err(io_err(&prev))?;
        }
        fs::rename(tmp, &path).map_err(io_err(&path))?;
        File::open(&self.dir)
            .and_then(|d| d.sync_all())
            .map_err(io_err(&self.dir))?;
        Ok(bytes.len() as u64)
    }

    /// Reads `name`: the current file, or (logged) the previous one if the current is refused.
    pub fn load(&self, name: &str) -> Result<(Checkpoint, Source), CheckpointError> {
        check_name(name)?;
        let path = self.path(name);
        let current = read_file(&path).and_then(|b| decode(&b, &path));
        let err = match current {
            Ok(c) => return Ok((c, Source::Current)),
            Err(e) => e,
        };
        let prev = self.prev_path(name);
        let missing = matches!(&err, CheckpointError::Io { source, .. } if source.kind() == io::ErrorKind::NotFound);
        match read_file(&prev).and_then(|b| decode(&b, &prev)) {
            Ok(c) => {
                if !missing {
                    warn!(checkpoint = %path.display(), error = %err, "checkpoint refused; using the previous one");
                }
                Ok((c, Source::Previous))
            }
            Err(_) if missing => Err(CheckpointError::NotFound(name.to_string())),
            Err(_) => {
                warn!(checkpoint = %path.display(), error = %err, "checkpoint refused and no good previous one");
                Err(err)
            }
        }
    }

    /// Every name with a checkpoint file, sorted, with what a load would give.
    pub fn list(&self) -> Result<Vec<Entry>, CheckpointError> {
        let mut names: Vec<String> = fs::read_dir(&self.dir)
            .map_err(io_err(&self.dir))?
            .flatten()
            .filter_map(|e| {
                let f = e.file_name().to_string_lossy().into_owned();
                let n = f
                    .strip_suffix(".ckpt")
                    .or_else(|| f.strip_suffix(".ckpt.prev"))?;
                check_name(n).is_ok().then(|| n.to_string())
            })
            .collect();
        names.sort();
        names.dedup();
        Ok(names
            .into_iter()
            .map(|name| Entry {
                bytes: fs::metadata(self.path(&name)).map_or(0, |m| m.len()),
                status: self.load(&name),
                last_failure: self.last_failure(&name),
                name,
            })
            .collect())
    }

    /// Deletes `name`'s files; returns whether any existed.
    pub fn remove(&self, name: &str) -> Result<bool, CheckpointError> {
        check_name(name)?;
        let mut any = false;
        for p in [self.path(name), self.prev_path(name)] {
            match fs::remove_file(&p) {
                Ok(()) => any = true,
                Err(e) if e.kind() == io::ErrorKind::NotFound => {}
                Err(e) => return Err(io_err(&p)(e)),
            }
        }
        let _ = fs::remove_file(self.failed_path(name));
        Ok(any)
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let len = f.metadata().map_err(io_err(path))?.len();
    if len > MAX_PAYLOAD_BYTES + HEADER_LEN as u64 {
        return Err(CheckpointError::Truncated {
            path: path.to_path_buf(),
            expected: MAX_PAYLOAD_BYTES,
            found: len,
        });
    }
    let mut b = Vec::with_capacity(len as usize);
    f.read_to_end(&mut b).map_err(io_err(path))?;
    Ok(b)
}

fn read_verified(path: &Path) -> Result<(), CheckpointError> {
    let b = read_file(path)?;
    verified_payload(&b, path).map(|_| ())
}
