//! `koopman.autosave_s`: the model in use goes to `koopman.save_path` every `autosave_s` seconds
//! once it changed, so a controller killed at any moment (SIGKILL, power loss) restarts warm
//! with `--model` instead of exploring again.
//!
//! Why a thread per save and a rename: YAML and the disk never run on the loop (a slow disk
//! would stall the ticks), and the file is written beside its final name, synced, then renamed
//! over it: a crash mid-write leaves the previous model whole, never half a file. The same
//! write serves `~/save_model`.

use crate::koopman::KoopmanModel;
use std::path::Path;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tracing::{debug, info, warn};

/// Write `model` to `path` atomically: a temporary file in the same directory, fsync, rename.
pub(super) fn write_model(path: &Path, model: &KoopmanModel) -> Result<(), String> {
    let text = model.to_yaml().map_err(|e| e.to_string())?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let fail = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(|e| fail(&e))?;
    std::io::Write::write_all(&mut tmp, text.as_bytes()).map_err(|e| fail(&e))?;
    tmp.as_file().sync_all().map_err(|e| fail(&e))?;
    tmp.persist(path).map_err(|e| fail(&e.error))?;
    Ok(())
}

/// The autosave of one controller: when it last saved which model version, and the outcomes
/// of the saves in flight.
pub(super) struct Autosave {
    last: Option<Instant>,
    /// The model version last handed to a save (0: none yet).
    saved_version: u32,
    busy: bool,
    done_tx: Sender<(u32, Result<(), String>)>,
    done_rx: Receiver<(u32, Result<(), String>)>,
    /// Saves that completed, and that failed.
    pub(super) saves: u64,
    pub(super) failures: u64,
}

impl Autosave {
    pub(super) fn new() -> Self {
        let (done_tx, done_rx) = channel();
        Self {
            last: None,
            saved_version: 0,
            busy: false,
            done_tx,
            done_rx,
            saves: 0,
            failures: 0,
        }
    }

    /// Called after each tick: collect finished saves; start one when `period_s` (> 0) has
    /// passed since the last and the model in use (`version`) is not the one saved. No
    /// allocation unless a save starts.
    pub(super) fn poll(
        &mut self,
        node: &str,
        now: Instant,
        period_s: f64,
        path: &str,
        model: Option<(&Arc<KoopmanModel>, u32)>,
    ) {
        while let Ok((version, r)) = self.done_rx.try_recv() {
            self.busy = false;
            match r {
                Ok(()) if self.saves == 0 => {
                    self.saves += 1;
                    info!(node = %node, path, version, "model autosaved (restart warm with --model {path}); further saves at debug level");
                }
                Ok(()) => {
                    self.saves += 1;
                    debug!(node = %node, path, version, "model autosaved");
                }
                Err(e) => {
                    self.failures += 1;
                    // a lost save is retried at the next period
                    self.saved_version = 0;
                    if self.failures <= 3 || self.failures.is_multiple_of(100) {
                        warn!(node = %node, failures = self.failures, "autosave failed: {e}");
                    }
                }
            }
        }
        let Some((model, version)) = model else {
            return;
        };
        let due = self
            .last
            .is_none_or(|t| now - t >= Duration::from_secs_f64(period_s));
        if period_s <= 0.0 || self.busy || version == self.saved_version || !due {
            return;
        }
        self.last = Some(now);
        self.saved_version = version;
        self.busy = true;
        let (model, path, tx) = (Arc::clone(model), path.to_string(), self.done_tx.clone());
        let spawned = std::thread::Builder::new()
            .name("knr-autosave".into())
            .spawn(move || {
                crate::rt::set_background();
                let _ = tx.send((version, write_model(Path::new(&path), &model)));
            });
        if let Err(e) = spawned {
            self.busy = false;
            let _ = self.done_tx.send((version, Err(format!("no thread: {e}"))));
        }
    }
}
