//! Interrupting a long job (generation, training, import) without losing
//! what it has written.
//!
//! [`stop_flag`] returns a flag that the job polls at its safe points (a
//! step, a scene, a frame). The first interrupt sets it and prints the
//! job's note; the job then saves what it has and exits with code 130. A
//! second interrupt prints the second note and quits at once, with code
//! 130, for a user who will not wait: everything written before is
//! complete, since every file is written atomically.
//!
//! The interrupts are Ctrl-C (SIGINT, or the console's Ctrl-C on Windows,
//! through the `ctrlc` crate) and, on Unix, SIGTERM (through `signal-hook`),
//! which job schedulers and `timeout` send before they kill a job. SIGHUP is
//! left alone, so that a job started with `nohup` keeps running when its
//! terminal closes. Neither crate needs unsafe code of ours.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// The exit code of an interrupted job (128 + SIGINT, the shell's code for
/// Ctrl-C).
pub const EXIT_INTERRUPTED: u8 = 130;

struct Handler {
    stop: Arc<AtomicBool>,
    notes: Mutex<Notes>,
    /// Why a signal could not be caught, if one could not.
    missing: Option<String>,
}

#[derive(Clone, Default)]
struct Notes {
    first: String,
    second: String,
    /// Printed instead while a [`Critical`] guard lives.
    critical: Option<String>,
}

static HANDLER: OnceLock<Handler> = OnceLock::new();

/// The process's stop flag, cleared, with the notes the next interrupts
/// print: `first` on the first (the job stops at its next safe point),
/// `second` on the second (the process exits now with
/// [`EXIT_INTERRUPTED`]). The signal handlers are installed on the first
/// call; later calls (one process running several jobs, as the tests do)
/// reuse them with their own notes.
///
/// The flag is always the one the handlers set. The second value says
/// which signals could not be caught, if any (each is installed on its
/// own): those end the process the default way, without saving.
pub fn stop_flag(first: &str, second: &str) -> (Arc<AtomicBool>, Option<String>) {
    let h = HANDLER.get_or_init(|| Handler {
        stop: Arc::new(AtomicBool::new(false)),
        notes: Mutex::new(Notes::default()),
        missing: install(),
    });
    if let Ok(mut n) = h.notes.lock() {
        *n = Notes {
            first: first.to_owned(),
            second: second.to_owned(),
            critical: None,
        };
    }
    h.stop.store(false, Ordering::SeqCst);
    (h.stop.clone(), h.missing.clone())
}

/// What an interrupt does; it runs on the signal crates' own threads, not
/// in a signal handler, so it may print and lock.
fn on_interrupt() {
    let Some(h) = HANDLER.get() else {
        // Only between installing the handlers and storing them.
        std::process::exit(i32::from(EXIT_INTERRUPTED));
    };
    let notes = h.notes.lock().map(|n| n.clone()).unwrap_or_default();
    if let Some(note) = notes.critical {
        // A step that must not be cut in two: no quitting now.
        h.stop.store(true, Ordering::SeqCst);
        crate::io::eprint_line(&format!("\n{note}"));
        return;
    }
    if h.stop.swap(true, Ordering::SeqCst) {
        crate::io::eprint_line(&format!("\n{}", notes.second));
        std::process::exit(i32::from(EXIT_INTERRUPTED));
    }
    crate::io::eprint_line(&format!("\n{}", notes.first));
}

/// While it lives, interrupts do not quit the process: they set the stop
/// flag and print its note. For a step that must not be cut in two (a
/// folder moved aside and another moved into its place); hold it for that
/// step alone.
pub struct Critical(());

impl Critical {
    /// Enters the critical step; `note` is what an interrupt then prints.
    pub fn enter(note: &str) -> Self {
        if let Some(h) = HANDLER.get() {
            if let Ok(mut n) = h.notes.lock() {
                n.critical = Some(note.to_owned());
            }
        }
        Self(())
    }
}

impl Drop for Critical {
    fn drop(&mut self) {
        if let Some(h) = HANDLER.get() {
            if let Ok(mut n) = h.notes.lock() {
                n.critical = None;
            }
        }
    }
}

/// Installs each handler on its own; `Some` lists those that failed.
fn install() -> Option<String> {
    let failed: Vec<String> = [
        ctrlc::set_handler(on_interrupt).map_err(|e| format!("no Ctrl-C handler ({e})")),
        install_sigterm(),
    ]
    .into_iter()
    .filter_map(Result::err)
    .collect();
    (!failed.is_empty()).then(|| failed.join("; "))
}

#[cfg(unix)]
fn install_sigterm() -> Result<(), String> {
    let why = |e: std::io::Error| format!("no SIGTERM handler ({e})");
    let mut signals =
        signal_hook::iterator::Signals::new([signal_hook::consts::SIGTERM]).map_err(why)?;
    std::thread::Builder::new()
        .name("sigterm".into())
        .spawn(move || {
            for _ in signals.forever() {
                on_interrupt();
            }
        })
        .map(drop)
        .map_err(why)
}

#[cfg(not(unix))]
fn install_sigterm() -> Result<(), String> {
    Ok(())
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    /// Sends `signal` to this test process with `kill`, and waits until
    /// the flag is up.
    fn raise_and_wait(signal: &str, flag: &AtomicBool) {
        let status = std::process::Command::new("kill")
            .args([signal, &std::process::id().to_string()])
            .status()
            .expect("kill runs");
        assert!(status.success());
        let t0 = Instant::now();
        while !flag.load(Ordering::SeqCst) {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{signal} did not set the flag"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// One test, since the flag is process-wide: a second interrupt would
    /// end the test process, so each job's first one is sent alone.
    #[test]
    fn sigint_and_sigterm_set_a_fresh_flag_for_each_job() {
        let (a, missing) = stop_flag("stopping a", "quitting a");
        assert_eq!(missing, None);
        assert!(!a.load(Ordering::SeqCst));
        raise_and_wait("-INT", &a);
        // The next job starts with the flag down, and SIGTERM raises it.
        let (b, _) = stop_flag("stopping b", "quitting b");
        assert!(!b.load(Ordering::SeqCst) && !a.load(Ordering::SeqCst));
        raise_and_wait("-TERM", &b);
        // A critical step: two interrupts set the flag, and the process
        // (this test) goes on.
        let (c, _) = stop_flag("stopping c", "quitting c");
        {
            let _step = Critical::enter("finishing c");
            raise_and_wait("-INT", &c);
            raise_and_wait("-INT", &c);
            // The second is handled while the step lasts (the flag was up
            // already): a handler that quit would end this test here.
            std::thread::sleep(Duration::from_millis(300));
        }
        stop_flag("", "");
    }
}
