//! Crash-safe checkpoints of a training run in its output folder.
//!
//! A checkpoint is several files (weights, config, shape prior, optimizer
//! moments, state). Writing them one by one over the previous ones would
//! leave a mix of two checkpoints if the process died half way. Instead
//! [`commit`] writes the whole checkpoint into a staging folder inside the
//! output folder ([`STAGING_DIR`]), the state file last, so that a staging
//! folder with a state file is complete. Only then does it move the files
//! into place, the state file last, and remove the staging folder.
//!
//! [`recover`], called before resuming, finishes a checkpoint that was
//! interrupted while its files were being moved: those still in the
//! staging folder are moved, and the run resumes from the new checkpoint.
//! It drops a staging folder without a state file, whose writing was
//! interrupted, and the run resumes from the previous checkpoint, which is
//! still whole. A model file that the new checkpoint lacks but the folder
//! holds (a class rescorer, say) is named by an `<name>.absent` marker in
//! the staging folder and removed when the marker is applied, so that
//! finishing twice is harmless.

use std::path::Path;

use crate::centre::CENTRE_FILE;
use crate::prior::PRIOR_FILE;
use crate::rescore::{LEGACY_RESCORER_FILE, RESCORER_FILE};
use crate::{Error, Result};

/// The staging folder inside a run's output folder.
pub const STAGING_DIR: &str = ".checkpoint.next";

/// Model files that a checkpoint may lack, and that then go from the
/// folder.
const OPTIONAL: [&str; 4] = [PRIOR_FILE, RESCORER_FILE, LEGACY_RESCORER_FILE, CENTRE_FILE];

const ABSENT: &str = ".absent";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.into(),
        source,
    }
}

/// Refuses to start a new run into `out` when it already holds a model
/// (`model.safetensors`) or a run's state file `state_name`: a new run
/// would overwrite it. The error names the file and says how to go on.
pub(crate) fn refuse_overwrite(out: &Path, state_name: &str) -> Result<()> {
    for name in [crate::detector::WEIGHTS_FILE, state_name] {
        let path = out.join(name);
        if path.exists() {
            return Err(Error::input(
                "out",
                format!(
                    "{} already exists: a new run would overwrite that model; continue its run \
                     with --resume, or train into another folder (nothing was changed)",
                    path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Writes a checkpoint into `out`: `write` fills a fresh staging folder
/// (its argument) with every file but the state, then the state file
/// `state_name` (contents `state`) goes in last, and [`finish`] moves
/// them all into `out`.
pub(crate) fn commit(
    out: &Path,
    state_name: &str,
    state: &[u8],
    write: impl FnOnce(&Path) -> Result<()>,
) -> Result<()> {
    let staging = out.join(STAGING_DIR);
    if staging.exists() {
        // Left by a crash while it was being written (recover drops such
        // a folder before a resume; a new run may still meet one).
        std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
    }
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    write(&staging)?;
    for name in OPTIONAL {
        if !staging.join(name).exists() {
            let marker = staging.join(format!("{name}{ABSENT}"));
            motfront::io::write_atomic(&marker, b"")?;
        }
    }
    motfront::io::write_atomic(&staging.join(state_name), state)?;
    finish(out, state_name)
}

/// Before a resume: finishes an interrupted checkpoint whose staging
/// folder is complete (holds `state_name`), or drops one that is not.
/// Returns whether a checkpoint was finished.
pub(crate) fn recover(out: &Path, state_name: &str) -> Result<bool> {
    let staging = out.join(STAGING_DIR);
    if !staging.is_dir() {
        return Ok(false);
    }
    if staging.join(state_name).is_file() {
        finish(out, state_name)?;
        Ok(true)
    } else {
        std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
        Ok(false)
    }
}

/// Before a resume from `out`: [`recover`], then checks that a checkpoint
/// (its state file `state_name`) is there. `what` names the run in the
/// error ("checkpoint", "voxel-stage checkpoint").
pub(crate) fn prepare_resume(out: &Path, state_name: &str, what: &str) -> Result<()> {
    recover(out, state_name)?;
    if out.join(state_name).is_file() {
        Ok(())
    } else {
        Err(Error::Model {
            path: out.into(),
            message: format!(
                "no {what} to resume ({state_name} is missing); leave out --resume to start anew"
            ),
        })
    }
}

/// Moves every file of the complete staging folder into `out` (applying
/// `.absent` markers), the state file last, then removes the folder.
/// Safe to run again after an interruption.
fn finish(out: &Path, state_name: &str) -> Result<()> {
    let staging = out.join(STAGING_DIR);
    let mut names: Vec<String> = Vec::new();
    for entry in std::fs::read_dir(&staging).map_err(io(&staging))? {
        let entry = entry.map_err(io(&staging))?;
        if entry.file_type().map_err(io(&staging))?.is_file() {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    for name in names.iter().filter(|n| n.as_str() != state_name) {
        let from = staging.join(name);
        if let Some(base) = name.strip_suffix(ABSENT) {
            let gone = out.join(base);
            if gone.is_file() {
                std::fs::remove_file(&gone).map_err(io(&gone))?;
            }
            std::fs::remove_file(&from).map_err(io(&from))?;
        } else {
            std::fs::rename(&from, out.join(name)).map_err(io(&from))?;
        }
    }
    let from = staging.join(state_name);
    std::fs::rename(&from, out.join(state_name)).map_err(io(&from))?;
    std::fs::remove_dir_all(&staging).map_err(io(&staging))
}

/// Refuses to resume the run whose state file is `state_path` on other
/// data than it was started on (`run`, as recorded; `None` for states
/// written before the data was recorded, which resume unchecked): the
/// data would change halfway through the run.
pub(crate) fn check_same_data(state_path: &Path, run: Option<&Path>, data: &Path) -> Result<()> {
    let Some(run) = run else {
        return Ok(());
    };
    let same = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
    if same(run) != same(data) {
        return Err(Error::input(
            "data",
            format!(
                "{} was started on {}, not {}: resume it on the same data, or start a new run \
                 in another folder",
                state_path.display(),
                run.display(),
                data.display()
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(p: &Path) -> String {
        std::fs::read_to_string(p).unwrap()
    }

    #[test]
    fn commit_replaces_the_files_and_removes_what_the_checkpoint_lacks() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        std::fs::write(out.join("w"), "old").unwrap();
        std::fs::write(out.join(RESCORER_FILE), "old rescorer").unwrap();
        std::fs::write(out.join("state"), "1").unwrap();
        commit(out, "state", b"2", |s| {
            std::fs::write(s.join("w"), "new").unwrap();
            std::fs::write(s.join(PRIOR_FILE), "prior").unwrap();
            Ok(())
        })
        .unwrap();
        assert_eq!(read(&out.join("w")), "new");
        assert_eq!(read(&out.join("state")), "2");
        assert_eq!(read(&out.join(PRIOR_FILE)), "prior");
        assert!(!out.join(RESCORER_FILE).exists());
        assert!(!out.join(STAGING_DIR).exists());
    }

    #[test]
    fn recover_finishes_a_complete_staging_folder_and_drops_an_incomplete_one() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        let staging = out.join(STAGING_DIR);
        // Interrupted while moving: "a" already moved, "b" and the
        // state not yet, a rescorer marker not yet applied.
        std::fs::create_dir_all(&staging).unwrap();
        std::fs::write(out.join("a"), "new a").unwrap();
        std::fs::write(out.join("b"), "old b").unwrap();
        std::fs::write(out.join("state"), "old").unwrap();
        std::fs::write(out.join(RESCORER_FILE), "old rescorer").unwrap();
        std::fs::write(staging.join("b"), "new b").unwrap();
        std::fs::write(staging.join(format!("{RESCORER_FILE}{ABSENT}")), "").unwrap();
        std::fs::write(staging.join("state"), "new").unwrap();
        assert!(recover(out, "state").unwrap());
        assert_eq!(read(&out.join("a")), "new a");
        assert_eq!(read(&out.join("b")), "new b");
        assert_eq!(read(&out.join("state")), "new");
        assert!(!out.join(RESCORER_FILE).exists() && !staging.exists());
        assert!(!recover(out, "state").unwrap(), "nothing left to finish");
        // Interrupted while writing: no state file, the old files stay.
        std::fs::create_dir_all(&staging).unwrap();
        std::fs::write(staging.join("a"), "half").unwrap();
        assert!(!recover(out, "state").unwrap());
        assert_eq!(read(&out.join("a")), "new a");
        assert!(!staging.exists());
    }
}
