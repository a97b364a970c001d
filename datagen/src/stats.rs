//! Dataset statistics in the layout of the paper's Table 1, read from the
//! `scene.json` files (images are not needed; use `mot inspect` for full
//! validation).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use motfront::io::{is_dataset_root, read_dataset_index, read_json};
use motfront::validate::check_sequence;
use motfront::{Class, Sequence};

use crate::{Error, Result};

/// Table 1 statistics of a generated set.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Stats {
    /// Scenes read.
    pub scenes: usize,
    /// Frames over all scenes.
    pub frames: usize,
    /// Objects per class.
    pub objects: BTreeMap<Class, usize>,
    /// Moving objects per class.
    pub moving: BTreeMap<Class, usize>,
    /// Fewest and most objects in a scene.
    pub objects_per_scene: (usize, usize),
    /// Fewest and most moving objects in a scene.
    pub moving_per_scene: (usize, usize),
}

impl Stats {
    /// Adds one sequence.
    pub fn add(&mut self, seq: &Sequence) {
        let n = seq.objects.len();
        let m = seq.objects.iter().filter(|o| o.moving).count();
        if self.scenes == 0 {
            self.objects_per_scene = (n, n);
            self.moving_per_scene = (m, m);
        }
        self.scenes += 1;
        self.frames += seq.frames.len();
        self.objects_per_scene = (
            self.objects_per_scene.0.min(n),
            self.objects_per_scene.1.max(n),
        );
        self.moving_per_scene = (
            self.moving_per_scene.0.min(m),
            self.moving_per_scene.1.max(m),
        );
        for o in &seq.objects {
            *self.objects.entry(o.class).or_default() += 1;
            if o.moving {
                *self.moving.entry(o.class).or_default() += 1;
            }
        }
    }

    fn avg(&self, map: &BTreeMap<Class, usize>) -> f64 {
        if self.scenes == 0 {
            0.0
        } else {
            map.values().sum::<usize>() as f64 / self.scenes as f64
        }
    }

    /// Average objects per scene.
    pub fn avg_objects(&self) -> f64 {
        self.avg(&self.objects)
    }

    /// Average moving objects per scene.
    pub fn avg_moving(&self) -> f64 {
        self.avg(&self.moving)
    }
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{:<28}{:>9}{:>9}", "", "objects", "moving")?;
        for c in Class::ALL {
            let n = self.objects.get(&c).copied().unwrap_or(0);
            let m = self.moving.get(&c).copied().unwrap_or(0);
            writeln!(
                f,
                "{:<28}{n:>9}{m:>9}",
                format!("Num of {}s", c.name().replace('_', " "))
            )?;
        }
        writeln!(f, "{:<28}{:>9}", "Dataset size (num scenes)", self.scenes)?;
        writeln!(f, "{:<28}{:>9}", "Num of frames", self.frames)?;
        writeln!(
            f,
            "{:<28}{:>9.2}{:>9.2}",
            "Avg. num obj. per scene",
            self.avg_objects(),
            self.avg_moving()
        )?;
        writeln!(
            f,
            "{:<28}{:>9}{:>9}",
            "Min-max obj. per scene",
            format!("{}-{}", self.objects_per_scene.0, self.objects_per_scene.1),
            format!("{}-{}", self.moving_per_scene.0, self.moving_per_scene.1)
        )
    }
}

/// The `scene.json` files of a dataset root (per `dataset.json`), a folder
/// of scene folders, or a single scene folder.
pub fn scene_files(dir: &Path) -> Result<Vec<PathBuf>> {
    if dir.join("scene.json").is_file() {
        return Ok(vec![dir.join("scene.json")]);
    }
    if is_dataset_root(dir) {
        let idx = read_dataset_index(dir)?;
        return Ok(idx
            .scenes
            .iter()
            .map(|s| dir.join(s).join("scene.json"))
            .collect());
    }
    let rd = std::fs::read_dir(dir).map_err(|source| Error::Io {
        path: dir.into(),
        source,
    })?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|source| Error::Io {
            path: dir.into(),
            source,
        })?;
        let p = e.path().join("scene.json");
        if p.is_file() {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// Reads and checks every `scene.json` under `dir` and gathers the stats.
pub fn dataset_stats(dir: &Path) -> Result<Stats> {
    let files = scene_files(dir)?;
    if files.is_empty() {
        return Err(Error::Io {
            path: dir.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no scene.json in it or in its subfolders (not a dataset or scene folder)",
            ),
        });
    }
    let mut st = Stats::default();
    for p in files {
        let seq: Sequence = read_json(&p)?;
        check_sequence(&p, &seq)?;
        st.add(&seq);
    }
    Ok(st)
}
