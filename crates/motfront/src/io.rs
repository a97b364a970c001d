//! Reading and writing the native on-disk layout (see `docs/dataset-format.md`).
//!
//! Every file write goes to a temporary file in the target directory and is
//! then renamed into place, so a reader never sees a half-written file. A
//! named pipe or device (`/dev/stdout`) is written in place instead.

use std::fs;
use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::scene::{Sequence, VoxelGrid, VOXEL_RES};
use crate::{Error, Result};

/// Writes `bytes` to `path` atomically: a temporary sibling file, fsync'd,
/// then renamed over `path`. Creates the parent directory. A file that is
/// replaced keeps its permissions; a new one gets the usual ones.
///
/// A symbolic link is followed, so that the file it names is replaced and
/// the link stays; an existing file that is not a regular file (a named
/// pipe, a terminal) or that is reached through a file-descriptor link
/// (`/dev/stdout`, `/proc/self/fd/N`) is written in place, where a rename
/// would put a regular file instead of it, or replace the file that the
/// descriptor writes to: through this process's own standard output or
/// error where it is one of them (so that the bytes follow what was
/// written there before, at the descriptor's position), else appended.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let (path, stream) = output_target(path).map_err(|e| Error::io(path, e))?;
    let path = path.as_path();
    if stream {
        return write_stream(path, bytes).map_err(|e| Error::io(path, e));
    }
    let (tmp, mut f) = TempFile::beside(path)?;
    // A new file already has the usual permissions: it was created here. A
    // replaced one's go on first, so that a private file's new bytes are
    // never readable by others.
    keep_mode(&f, path)?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .map_err(|e| Error::io(path, e))?;
    drop(f);
    tmp.rename_to(path)
}

/// Writes `bytes` to a stream `path` (see [`write_atomic`]).
fn write_stream(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    match std_stream_of(path) {
        Some(StdStream::Out) => {
            let mut out = std::io::stdout().lock();
            out.write_all(bytes).and_then(|()| out.flush())
        }
        Some(StdStream::Err) => std::io::stderr().lock().write_all(bytes),
        None => fs::OpenOptions::new()
            .append(true)
            .open(path)
            .and_then(|mut f| f.write_all(bytes)),
    }
}

/// Whether `path` is the file, pipe or terminal that this process's
/// standard output writes to (`/dev/stdout`, or the file it is redirected
/// to: device and inode).
pub fn is_stdout_path(path: &Path) -> bool {
    std_stream_of(path) == Some(StdStream::Out)
}

/// Parses a command-line flag that names a folder, refusing `-`: a user
/// may expect standard output, and would get a folder named `-`.
pub fn parse_folder_arg(s: &str) -> std::result::Result<PathBuf, String> {
    folder_arg(s, "a folder cannot be standard output")
}

/// Parses a command-line flag that names a folder to read, refusing `-`
/// (standard input cannot hold a folder) and the empty path.
pub fn parse_input_folder_arg(s: &str) -> std::result::Result<PathBuf, String> {
    folder_arg(s, "standard input cannot hold a folder")
}

/// A folder flag's value: not `-` (`dash` says why) nor empty.
fn folder_arg(s: &str, dash: &str) -> std::result::Result<PathBuf, String> {
    match s {
        "-" => Err(format!(
            "{dash}; give a folder path (./- if that is really its name)"
        )),
        "" => Err("an empty path; give a folder path (. for the current folder)".into()),
        _ => Ok(s.into()),
    }
}

/// This process's standard output or error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StdStream {
    Out,
    Err,
}

/// Which of this process's standard output and error `path` is (the same
/// file, pipe or terminal: device and inode), if either.
fn std_stream_of(path: &Path) -> Option<StdStream> {
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        use std::os::unix::fs::MetadataExt;
        let target = fs::metadata(path).ok()?;
        let same = |fd: std::io::Result<std::os::fd::OwnedFd>| {
            fd.and_then(|fd| fs::File::from(fd).metadata())
                .is_ok_and(|m| (m.dev(), m.ino()) == (target.dev(), target.ino()))
        };
        if same(std::io::stdout().as_fd().try_clone_to_owned()) {
            return Some(StdStream::Out);
        }
        if same(std::io::stderr().as_fd().try_clone_to_owned()) {
            return Some(StdStream::Err);
        }
    }
    #[cfg(not(unix))]
    let _ = path;
    None
}

/// [`write_atomic`] for a file that another library writes to a path of
/// its own (safetensors): `write` writes the temporary file, which is then
/// renamed over `path`, links followed. A named pipe or device gets the
/// temporary file's bytes in place (the temporary file then lies in the
/// system's temporary folder). The temporary file is removed on failure
/// (also when `write` panics).
pub fn write_atomic_via<E: From<Error>>(
    path: &Path,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    let (target, stream) = output_target(path).map_err(|e| Error::io(path, e))?;
    let (tmp, f) = if stream {
        let name = target.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        TempFile::in_dir(&std::env::temp_dir(), name).map_err(|e| Error::io(&target, e))?
    } else {
        TempFile::beside(&target)?
    };
    drop(f);
    write(&tmp.path)?;
    if stream {
        let bytes = read_bytes(&tmp.path)?;
        return write_atomic(&target, &bytes).map_err(E::from);
    }
    // The writer's own temporary file may be private (`0o600`). Best
    // effort: some file systems (vfat, CIFS) refuse chmod.
    let written = fs::File::open(&tmp.path).map_err(|e| Error::io(&target, e))?;
    if !keep_mode(&written, &target)? {
        let _ = give_default_mode(&tmp.path);
    }
    written.sync_all().map_err(|e| Error::io(&target, e))?;
    drop(written);
    tmp.rename_to(&target).map_err(E::from)
}

/// A temporary file created exclusively under a name no other writer uses
/// (`.NAME.PID.N.tmp`, the next `N` where one exists), removed when dropped
/// unless renamed into place.
struct TempFile {
    path: PathBuf,
    done: bool,
}

impl TempFile {
    /// In `path`'s folder, which is created; with the file, open for
    /// writing.
    fn beside(path: &Path) -> Result<(Self, fs::File)> {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        create_dir(dir, path)?;
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("out");
        Self::in_dir(dir, name).map_err(|e| Error::io(path, e))
    }

    /// In `dir`, named after `name`; with the file, open for writing.
    fn in_dir(dir: &Path, name: &str) -> std::io::Result<(Self, fs::File)> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        loop {
            let n = NEXT.fetch_add(1, Ordering::Relaxed);
            let path = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(f) => return Ok((Self { path, done: false }, f)),
                // Another process with this id (in another container) or
                // a file planted under the name: take the next one.
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(e),
            }
        }
    }

    /// Renames the file over `target`.
    fn rename_to(mut self, target: &Path) -> Result<()> {
        fs::rename(&self.path, target).map_err(|e| Error::io(target, e))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.done {
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// Creates the folder `dir` and its parents; an error names `shown`. A
/// file in the way (`dataset.json/x.csv`) is named as such, where the
/// system says only "File exists".
fn create_dir(dir: &Path, shown: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| match dir.ancestors().find(|a| a.is_file()) {
        Some(f) => Error::io(
            shown,
            std::io::Error::other(format!("{} is a file, not a folder", f.display())),
        ),
        None => Error::io(shown, e),
    })
}

/// Gives the open temporary file `tmp` the permissions of the file it
/// replaces; `false` where there is none. A file system that refuses
/// chmod (vfat, CIFS) leaves the file as it was created, unless that would
/// open a file to users the replaced one was closed to: then it is an
/// error.
fn keep_mode(tmp: &fs::File, target: &Path) -> Result<bool> {
    let m = match fs::metadata(target) {
        Ok(m) if m.is_file() => m,
        _ => return Ok(false),
    };
    if let Err(e) = tmp.set_permissions(m.permissions()) {
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let now = tmp.metadata().map_or(0o777, |t| t.permissions().mode());
            if now & !m.permissions().mode() & 0o777 != 0 {
                return Err(Error::io(target, e));
            }
        }
        #[cfg(not(unix))]
        let _ = e;
    }
    Ok(true)
}

/// Whether `p` is a link to a file descriptor: an entry of a `/proc/PID/fd`
/// or `/proc/PID/task/TID/fd` folder (`/dev/fd/N` and `/proc/self/fd/N`
/// among them, however spelled: the folder is resolved first), whose
/// target names the file the descriptor writes to (or `pipe:[N]`): it must
/// be written through, not replaced.
fn is_descriptor_link(p: &Path) -> bool {
    // Elsewhere (macOS, the BSDs) `/dev/fd` is a file system of its own.
    #[cfg(not(target_os = "linux"))]
    if p.starts_with("/dev/fd") {
        return true;
    }
    let Some(dir) = p.parent().and_then(|d| fs::canonicalize(d).ok()) else {
        return false;
    };
    let parts: Vec<_> = dir.components().map(|c| c.as_os_str().to_owned()).collect();
    let is = |i: usize, s: &str| parts.get(i).is_some_and(|c| c == s);
    // ["/", "proc", PID, "fd"] or ["/", "proc", PID, "task", TID, "fd"].
    is(1, "proc")
        && ((parts.len() == 4 && is(3, "fd")) || (parts.len() == 6 && is(3, "task") && is(5, "fd")))
}

/// Where a write to `path` goes, and whether it is a stream to write in
/// place (an existing named pipe, character device or socket, or a file
/// reached through a file-descriptor link such as `/dev/stdout`; links
/// followed) rather than a file to replace atomically (`path` with its
/// symbolic links followed, to a target that may not exist yet).
pub fn output_target(path: &Path) -> std::io::Result<(PathBuf, bool)> {
    if fs::metadata(path).is_ok_and(|m| !m.is_file() && !m.is_dir()) {
        return Ok((path.to_path_buf(), true));
    }
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        if is_descriptor_link(&p) {
            return Ok((path.to_path_buf(), true));
        }
        match fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = fs::read_link(&p)?;
                p = if to.is_absolute() {
                    to
                } else {
                    p.parent().unwrap_or(Path::new(".")).join(to)
                };
            }
            _ => return Ok((p, false)),
        }
    }
    Err(std::io::Error::other("too many levels of symbolic links"))
}

/// The leaves where two JSON values differ, each as `path: a in the run,
/// b now` (`path` starts at `root`; keys in order, a missing key reads as
/// `null`). For comparing the settings a run was started with to a
/// resume's, naming each difference.
pub fn json_diffs(root: &str, run: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    json_diffs_as(root, run, now, ("in the run", "now"))
}

/// [`json_diffs`] with other words for the two sides: `path: a A, b B` for
/// `labels = (A, B)` (`("in that scene", "in this run")`, say).
pub fn json_diffs_as(
    root: &str,
    a: &serde_json::Value,
    b: &serde_json::Value,
    labels: (&str, &str),
) -> Vec<String> {
    fn walk(
        path: &str,
        a: &serde_json::Value,
        b: &serde_json::Value,
        labels: (&str, &str),
        out: &mut Vec<String>,
    ) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                let null = serde_json::Value::Null;
                for k in keys {
                    walk(
                        &format!("{path}.{k}"),
                        x.get(k).unwrap_or(&null),
                        y.get(k).unwrap_or(&null),
                        labels,
                        out,
                    );
                }
            }
            (a, b) if a != b => out.push(format!("{path}: {a} {}, {b} {}", labels.0, labels.1)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(root, a, b, labels, &mut out);
    out
}

/// Checks, before a long job, that [`write_atomic`] will be able to write
/// `path` at its end: its folder is created (as `write_atomic` would) and
/// a probe file is created in it and removed. An error names the path.
pub fn check_writable(path: &Path) -> Result<()> {
    let (path, stream) = output_target(path).map_err(|e| Error::io(path, e))?;
    if stream {
        // Opening a named pipe for writing would wait for its reader; a
        // descriptor that is not open (`/dev/fd/7`) is refused now, not
        // after the job.
        return match fs::metadata(&path) {
            Ok(_) => Ok(()),
            // A pipe or device that exists was found: what is missing is a
            // descriptor's target.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(Error::io(
                &path,
                std::io::Error::other("a file descriptor that is not open in this process"),
            )),
            Err(e) => Err(Error::io(&path, e)),
        };
    }
    let path = path.as_path();
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    create_dir(dir, path)?;
    if path.is_dir() {
        return Err(Error::io(
            path,
            std::io::Error::other("is a folder, not a file path"),
        ));
    }
    drop(TempFile::in_dir(dir, "write-probe").map_err(|e| Error::io(path, e))?);
    Ok(())
}

/// Gives `path` the permissions a file newly created beside it gets (on
/// Unix `0o666` less the umask; elsewhere nothing changes). Writers that
/// go through `tempfile` (safetensors' own atomic save) leave `0o600`
/// files, which other users cannot read, where the JSON written with
/// [`write_atomic`] beside them is `0o644` under the usual umask. Call it
/// on the temporary file before the rename.
pub fn give_default_mode(path: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let (_probe, f) = TempFile::in_dir(dir, "mode-probe").map_err(|e| Error::io(dir, e))?;
        let mode = f.metadata().map_err(|e| Error::io(dir, e))?;
        fs::set_permissions(path, mode.permissions()).map_err(|e| Error::io(path, e))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).map_err(|e| Error::io(path, e))
}

/// Writes `text` and a newline to standard error, ignoring failure. Unlike
/// `eprintln!`, a closed stderr (`mot track … 2>&1 | head -1`) does not
/// panic: the diagnostics are lost, the work and its outputs are not.
pub fn eprint_line(text: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{text}");
}

/// Writes `text` to standard output and flushes it. Unlike `print!`, a
/// closed pipe (`mot eval | head`) is an error the caller returns, not a
/// panic: of kind `BrokenPipe`, carrying [`StdoutClosed`], so that
/// [`crate::is_closed_stdout`] tells it from any other broken pipe.
pub fn print(text: &str) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::BrokenPipe {
                std::io::Error::new(std::io::ErrorKind::BrokenPipe, StdoutClosed)
            } else {
                e
            }
        })
}

/// The reader of standard output went away ([`print`]'s error).
#[derive(Debug)]
pub struct StdoutClosed;

impl std::fmt::Display for StdoutClosed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("standard output is closed")
    }
}

impl std::error::Error for StdoutClosed {}

/// Serializes `value` as pretty JSON and writes it atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut s = serde_json::to_vec_pretty(value).map_err(|e| Error::Json {
        path: path.into(),
        field: String::new(),
        message: e.to_string(),
    })?;
    s.push(b'\n');
    write_atomic(path, &s)
}

/// Reads and strictly parses a JSON file. Errors name the file and the JSON
/// path of the offending field.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = read_bytes(path)?;
    // A byte-order mark (some Windows editors write one) is not JSON, but
    // it is not an error in the file's content either.
    let body = bytes.strip_prefix(b"\xef\xbb\xbf").unwrap_or(&bytes);
    let de = &mut serde_json::Deserializer::from_slice(body);
    serde_path_to_error::deserialize(de).map_err(|e| {
        // At the top level (an empty or cut-short file) the path is `.`
        // or `?`, which names nothing: a file that is not JSON at all says
        // so instead.
        let path_name = e.path().to_string();
        let inner = e.into_inner();
        let field = match path_name {
            p if p != "." && p != "?" => p,
            _ if inner.is_eof() => "(end of file)".to_string(),
            _ if inner.is_syntax() => "(JSON syntax)".to_string(),
            _ => "(document)".to_string(),
        };
        let mut message = inner.to_string();
        if inner.is_eof() {
            message += " (the file ends early: cut short while it was written or copied?)";
        }
        if let Some(word) = non_json_number(body, inner.line(), inner.column()) {
            message += &format!(
                " (`{word}` is not a JSON number: JSON has no NaN or infinity; the writer \
                 produced a non-finite value)"
            );
        }
        Error::Json {
            path: path.into(),
            field,
            message,
        }
    })
}

/// `NaN` or `Infinity` (as Python's json module writes non-finite floats)
/// as a bare value (not inside a string or a longer word) within a few
/// bytes of the 1-based `line` and `column` serde_json reported.
fn non_json_number(body: &[u8], line: usize, column: usize) -> Option<&'static str> {
    let l = body.split(|&b| b == b'\n').nth(line.checked_sub(1)?)?;
    let (from, to) = (
        column.saturating_sub(12).min(l.len()),
        (column + 10).min(l.len()),
    );
    let word = |b: u8| b.is_ascii_alphanumeric() || b == b'"' || b == b'_';
    ["NaN", "Infinity"].into_iter().find(|w| {
        (from..to.saturating_sub(w.len() - 1)).any(|i| {
            l[i..].starts_with(w.as_bytes())
                && (i == 0 || !word(l[i - 1]))
                && l.get(i + w.len()).is_none_or(|&b| !word(b))
        })
    })
}

fn encode_png(
    path: &Path,
    w: u32,
    h: u32,
    bytes: &[u8],
    color: image::ExtendedColorType,
) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::with_capacity(bytes.len() / 2 + 1024);
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(bytes, w, h, color)
    .map_err(|e| Error::image(path, format!("encoding PNG: {e}")))?;
    Ok(out)
}

fn check_len(path: &Path, w: u32, h: u32, channels: usize, len: usize) -> Result<()> {
    let want = w as usize * h as usize * channels;
    if len != want {
        return Err(Error::image(
            path,
            format!("buffer has {len} values, {w}x{h}x{channels} needs {want}"),
        ));
    }
    Ok(())
}

/// Encodes an 8-bit RGB image (row-major, `3·w·h` bytes) as PNG bytes.
pub fn encode_rgb8(path: &Path, w: u32, h: u32, rgb: &[u8]) -> Result<Vec<u8>> {
    check_len(path, w, h, 3, rgb.len())?;
    encode_png(path, w, h, rgb, image::ExtendedColorType::Rgb8)
}

/// Encodes a 16-bit single-channel image as PNG bytes.
pub fn encode_gray16(path: &Path, w: u32, h: u32, v: &[u16]) -> Result<Vec<u8>> {
    check_len(path, w, h, 1, v.len())?;
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_ne_bytes()).collect();
    encode_png(path, w, h, &bytes, image::ExtendedColorType::L16)
}

/// Encodes a 16-bit RGB image (`3·w·h` values) as PNG bytes.
pub fn encode_rgb16(path: &Path, w: u32, h: u32, v: &[u16]) -> Result<Vec<u8>> {
    check_len(path, w, h, 3, v.len())?;
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_ne_bytes()).collect();
    encode_png(path, w, h, &bytes, image::ExtendedColorType::Rgb16)
}

fn decode_png(path: &Path) -> Result<image::DynamicImage> {
    let bytes = read_bytes(path)?;
    image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| Error::image(path, format!("decoding PNG: {e}")))
}

/// Reads an 8-bit RGB PNG: `(width, height, pixels)`.
pub fn read_rgb8(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    match decode_png(path)? {
        image::DynamicImage::ImageRgb8(im) => Ok((im.width(), im.height(), im.into_raw())),
        other => Err(Error::image(
            path,
            format!("expected 8-bit RGB, found {:?}", other.color()),
        )),
    }
}

/// Reads a 16-bit single-channel PNG.
pub fn read_gray16(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    match decode_png(path)? {
        image::DynamicImage::ImageLuma16(im) => Ok((im.width(), im.height(), im.into_raw())),
        other => Err(Error::image(
            path,
            format!("expected 16-bit grey, found {:?}", other.color()),
        )),
    }
}

/// Reads a 16-bit RGB PNG.
pub fn read_rgb16(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    match decode_png(path)? {
        image::DynamicImage::ImageRgb16(im) => Ok((im.width(), im.height(), im.into_raw())),
        other => Err(Error::image(
            path,
            format!("expected 16-bit RGB, found {:?}", other.color()),
        )),
    }
}

/// Name of the depth channel in depth EXR files.
pub const DEPTH_CHANNEL: &str = "Z";

/// Encodes a depth map (f32 metres, row-major) as a single-channel `Z`
/// EXR (ZIP-compressed, f32).
pub fn encode_depth_exr(path: &Path, w: u32, h: u32, depth: &[f32]) -> Result<Vec<u8>> {
    use exr::prelude::{
        AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes,
        WritableImage,
    };
    check_len(path, w, h, 1, depth.len())?;
    let (wu, hu) = (w as usize, h as usize);
    let channel = AnyChannel::new(DEPTH_CHANNEL, FlatSamples::F32(depth.to_vec()));
    let layer = Layer::new(
        (wu, hu),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(std::iter::once(channel).collect()),
    );
    let image = Image::from_layer(layer);
    let mut out = Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut out)
        .map_err(|e| Error::image(path, format!("encoding EXR: {e}")))?;
    Ok(out.into_inner())
}

/// Reads a depth EXR written by [`encode_depth_exr`] (or any EXR with an
/// f32 or f16 `Z` channel).
pub fn read_depth_exr(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    read_exr_channel(path, false)
}

/// Reads an EXR's f32 or f16 `Z` channel, or with `only_channel` also the
/// single channel of a file that has no `Z` (sensor tools name it `Y`,
/// `R` or `depth`).
pub(crate) fn read_exr_channel(path: &Path, only_channel: bool) -> Result<(u32, u32, Vec<f32>)> {
    use exr::prelude::{read, FlatSamples, ReadChannels, ReadLayers};
    let bytes = read_bytes(path)?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(|e| Error::image(path, format!("decoding EXR: {e}")))?;
    let layer = &image.layer_data;
    let size = layer.size;
    let ch = layer
        .channel_data
        .list
        .iter()
        .find(|c| c.name.eq(DEPTH_CHANNEL))
        .or(match layer.channel_data.list.as_slice() {
            [only] if only_channel => Some(only),
            _ => None,
        })
        .ok_or_else(|| {
            let names: Vec<String> = layer
                .channel_data
                .list
                .iter()
                .map(|c| format!("`{}`", c.name))
                .collect();
            Error::image(
                path,
                format!("no `{DEPTH_CHANNEL}` channel (it has {})", names.join(", ")),
            )
        })?;
    let data = match &ch.sample_data {
        FlatSamples::F32(v) => v.clone(),
        FlatSamples::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
        FlatSamples::U32(_) => {
            return Err(Error::image(path, "depth channel is u32, expected f32"))
        }
    };
    Ok((size.0 as u32, size.1 as u32, data))
}

/// Encodes a 32³ voxel grid as a numpy `.npy` (v1.0, `|u1`, C order,
/// shape `(32, 32, 32)`).
pub fn encode_voxels_npy(grid: &VoxelGrid) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '|u1', 'fortran_order': False, 'shape': ({VOXEL_RES}, {VOXEL_RES}, {VOXEL_RES}), }}"
    );
    // Magic (6) + version (2) + header length (2) + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + grid.data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&grid.data);
    out
}

/// Reads a voxel grid written by [`encode_voxels_npy`]. Values must be 0 or 1.
pub fn read_voxels_npy(path: &Path) -> Result<VoxelGrid> {
    let bytes = read_bytes(path)?;
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(Error::image(path, "not a .npy file (bad magic)"));
    }
    if bytes[6] != 1 {
        return Err(Error::image(
            path,
            format!("unsupported .npy version {}", bytes[6]),
        ));
    }
    let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = bytes
        .get(10..10 + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| Error::image(path, "truncated .npy header"))?;
    let compact: String = header.chars().filter(|c| !c.is_whitespace()).collect();
    if !compact.contains("'descr':'|u1'") && !compact.contains("'descr':'<u1'") {
        return Err(Error::invalid(
            path,
            "descr",
            format!("expected '|u1', header is {header:?}"),
        ));
    }
    if !compact.contains("'fortran_order':False") {
        return Err(Error::invalid(path, "fortran_order", "expected False"));
    }
    if !compact.contains(&format!("'shape':({VOXEL_RES},{VOXEL_RES},{VOXEL_RES})")) {
        return Err(Error::invalid(
            path,
            "shape",
            format!("expected (32, 32, 32), header is {header:?}"),
        ));
    }
    let data = &bytes[10 + hlen..];
    let n = VOXEL_RES.pow(3);
    if data.len() != n {
        return Err(Error::invalid(
            path,
            "data",
            format!("{} bytes, expected {n}", data.len()),
        ));
    }
    if let Some(i) = data.iter().position(|&v| v > 1) {
        return Err(Error::invalid(
            path,
            format!("data[{i}]"),
            format!("value {} is not 0 or 1", data[i]),
        ));
    }
    Ok(VoxelGrid {
        data: data.to_vec(),
    })
}

/// Encodes a NOCS coordinate in [−0.5, 0.5] to its 16-bit PNG value.
pub fn nocs_to_u16(v: f64) -> u16 {
    ((v + 0.5).clamp(0.0, 1.0) * 65535.0).round() as u16
}

/// Decodes a 16-bit NOCS PNG value to a coordinate in [−0.5, 0.5].
pub fn u16_to_nocs(v: u16) -> f64 {
    f64::from(v) / 65535.0 - 0.5
}

/// The images of one frame, decoded. All buffers are row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameImages {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 8-bit RGB, `3·w·h`.
    pub rgb: Vec<u8>,
    /// Depth in metres, `w·h`; 0 = no measurement.
    pub depth: Vec<f32>,
    /// Instance ids, `w·h`; 0 = background.
    pub instance: Vec<u16>,
    /// NOCS as 16-bit RGB, `3·w·h` (see [`u16_to_nocs`]).
    pub nocs: Vec<u16>,
}

impl FrameImages {
    /// Blank images (black, no depth, background) of the given size.
    pub fn blank(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            rgb: vec![0; 3 * n],
            depth: vec![0.0; n],
            instance: vec![0; n],
            nocs: vec![0; 3 * n],
        }
    }
}

/// A scene folder and the paths of its files.
#[derive(Clone, Debug)]
pub struct SceneDir {
    root: PathBuf,
}

impl SceneDir {
    /// The scene folder at `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// `scene.json`; written last, so its presence marks a complete scene.
    pub fn scene_json(&self) -> PathBuf {
        self.root.join("scene.json")
    }
    /// `rgb/NNNN.png`.
    pub fn rgb(&self, frame: usize) -> PathBuf {
        self.root.join("rgb").join(format!("{frame:04}.png"))
    }
    /// `depth/NNNN.exr`.
    pub fn depth(&self, frame: usize) -> PathBuf {
        self.root.join("depth").join(format!("{frame:04}.exr"))
    }
    /// `instance/NNNN.png`.
    pub fn instance(&self, frame: usize) -> PathBuf {
        self.root.join("instance").join(format!("{frame:04}.png"))
    }
    /// `nocs/NNNN.png`.
    pub fn nocs(&self, frame: usize) -> PathBuf {
        self.root.join("nocs").join(format!("{frame:04}.png"))
    }
    /// `voxels/<instance>.npy`.
    pub fn voxels(&self, instance_id: u32) -> PathBuf {
        self.root.join("voxels").join(format!("{instance_id}.npy"))
    }

    /// Reads `scene.json` strictly (see [`crate::validate`] for the rules).
    /// Its `name` is not compared with the folder's here (library callers
    /// may read a scene from anywhere); [`crate::validate::validate_scene`]
    /// and `mot`'s commands check it.
    pub fn read_sequence(&self) -> Result<Sequence> {
        let path = self.scene_json();
        let seq: Sequence = read_json(&path)?;
        crate::validate::check_sequence(&path, &seq)?;
        Ok(seq)
    }

    /// Writes `scene.json` atomically. Write it after all other files.
    pub fn write_sequence(&self, seq: &Sequence) -> Result<()> {
        write_json(&self.scene_json(), seq)
    }

    /// Writes the four images of frame `index` atomically.
    pub fn write_frame(&self, index: usize, im: &FrameImages) -> Result<()> {
        let (w, h) = (im.width, im.height);
        let p = self.rgb(index);
        write_atomic(&p, &encode_rgb8(&p, w, h, &im.rgb)?)?;
        let p = self.depth(index);
        write_atomic(&p, &encode_depth_exr(&p, w, h, &im.depth)?)?;
        let p = self.instance(index);
        write_atomic(&p, &encode_gray16(&p, w, h, &im.instance)?)?;
        let p = self.nocs(index);
        write_atomic(&p, &encode_rgb16(&p, w, h, &im.nocs)?)?;
        Ok(())
    }

    /// Reads frame `index`, checking sizes and depth values (finite, ≥ 0).
    pub fn read_frame(&self, seq: &Sequence, index: usize) -> Result<FrameImages> {
        let (rgb, depth) = self.read_rgbd(seq, index)?;
        let (w, h) = (seq.intrinsics.width, seq.intrinsics.height);
        let p = self.instance(index);
        let (iw, ih, instance) = read_gray16(&p)?;
        check_size(&p, (iw, ih), (w, h))?;
        let p = self.nocs(index);
        let (nw, nh, nocs) = read_rgb16(&p)?;
        check_size(&p, (nw, nh), (w, h))?;
        Ok(FrameImages {
            width: w,
            height: h,
            rgb,
            depth,
            instance,
            nocs,
        })
    }

    /// Reads frame `index`'s RGB and depth only (what a detector needs),
    /// with [`SceneDir::read_frame`]'s checks: the sizes match the
    /// intrinsics and every depth is a finite, non-negative distance.
    pub fn read_rgbd(&self, seq: &Sequence, index: usize) -> Result<(Vec<u8>, Vec<f32>)> {
        let (w, h) = (seq.intrinsics.width, seq.intrinsics.height);
        let p = self.rgb(index);
        let (rw, rh, rgb) = read_rgb8(&p)?;
        check_size(&p, (rw, rh), (w, h))?;
        Ok((rgb, self.read_depth(seq, index)?))
    }

    /// Reads frame `index`'s depth map in metres, checked as
    /// [`SceneDir::read_rgbd`] checks it: its size matches the intrinsics,
    /// and every value is a finite, non-negative distance (0: no
    /// measurement).
    pub fn read_depth(&self, seq: &Sequence, index: usize) -> Result<Vec<f32>> {
        let (w, h) = (seq.intrinsics.width, seq.intrinsics.height);
        let p = self.depth(index);
        let (dw, dh, depth) = read_depth_exr(&p)?;
        check_size(&p, (dw, dh), (w, h))?;
        if let Some(i) = depth.iter().position(|d| !d.is_finite() || *d < 0.0) {
            return Err(Error::invalid(
                &p,
                format!(
                    "{DEPTH_CHANNEL}[x={}, y={}]",
                    i % w as usize,
                    i / w as usize
                ),
                format!("depth {} is not a finite, non-negative distance", depth[i]),
            ));
        }
        Ok(depth)
    }

    /// Writes the voxel grid of an object atomically.
    pub fn write_voxels(&self, instance_id: u32, grid: &VoxelGrid) -> Result<()> {
        write_atomic(&self.voxels(instance_id), &encode_voxels_npy(grid))
    }

    /// Reads the voxel grid of an object. A grid with no occupied voxel is
    /// an error: it is a shape of nothing (a failed voxelisation), which
    /// would score a 3D IoU of 0 against any prediction.
    pub fn read_voxels(&self, instance_id: u32) -> Result<VoxelGrid> {
        let path = self.voxels(instance_id);
        let grid = read_voxels_npy(&path)?;
        if grid.data.iter().all(|&v| v == 0) {
            return Err(Error::invalid(
                path,
                "(grid)",
                format!("object {instance_id}'s voxel grid has no occupied voxel"),
            ));
        }
        Ok(grid)
    }
}

/// An image at `path` of size `got` must have the scene's size `want`.
fn check_size(path: &Path, got: (u32, u32), want: (u32, u32)) -> Result<()> {
    if got != want {
        return Err(Error::invalid(
            path,
            "size",
            format!(
                "{}x{}, but scene.json intrinsics say {}x{}",
                got.0, got.1, want.0, want.1
            ),
        ));
    }
    Ok(())
}

/// The dataset index, `dataset.json` at the dataset root.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct DatasetIndex {
    /// Format version.
    pub format_version: u32,
    /// Every scene folder name, sorted.
    pub scenes: Vec<String>,
    /// Scene names per split.
    pub splits: Splits,
}

/// Train / val / test scene names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Splits {
    /// Training scenes.
    pub train: Vec<String>,
    /// Validation scenes.
    pub val: Vec<String>,
    /// Test scenes.
    pub test: Vec<String>,
}

/// Path of the dataset index under a root.
pub fn dataset_json(root: &Path) -> PathBuf {
    root.join("dataset.json")
}

/// `path` made absolute with its symbolic links resolved, for a path that
/// may not exist yet: its nearest existing ancestor canonicalized, then the
/// rest. A `..` steps up from where the path has got to, resolved when that
/// exists (so `new/../ds` is `ds`, and `link/..` the link target's
/// parent). `None` when no ancestor resolves.
pub fn resolve_path(path: &Path) -> Option<PathBuf> {
    use std::path::Component;
    let mut walked = std::env::current_dir().ok()?;
    for c in path.components() {
        match c {
            Component::ParentDir => {
                if let Ok(real) = walked.canonicalize() {
                    walked = real;
                }
                walked.pop();
            }
            Component::CurDir => {}
            other => walked.push(other),
        }
    }
    let mut rest = Vec::new();
    let mut p = walked.as_path();
    loop {
        if let Ok(c) = p.canonicalize() {
            return Some(rest.iter().rev().fold(c, |acc: PathBuf, n| acc.join(n)));
        }
        // `walked` is absolute: its parents end at the root.
        rest.push(p.file_name()?.to_os_string());
        p = p.parent()?;
    }
}

/// The scene folder (a folder holding `scene.json`) that `path` lies in,
/// or with `or_is`, also `path` itself when it is one; resolved as
/// [`resolve_path`] does, for a path that may not exist yet. An output
/// there would replace or mix with the scene's files.
pub fn enclosing_scene(path: &Path, or_is: bool) -> Option<PathBuf> {
    let real = resolve_path(path)?;
    real.ancestors()
        .skip(usize::from(!or_is))
        .find(|p| p.join("scene.json").is_file())
        .map(Path::to_path_buf)
}

/// Whether `dir` is a dataset root (has a `dataset.json`).
pub fn is_dataset_root(dir: &Path) -> bool {
    // `exists`, not `is_file`: a folder named dataset.json is then an
    // error naming it when the index is read, rather than making the root
    // a folder of scene folders.
    dataset_json(dir).exists()
}

/// The complete scene folders (with `scene.json`) directly inside `dir`,
/// hidden ones aside, in [`crate::import::natural_cmp`] order of their
/// names: a folder of imported captures.
pub fn child_scenes(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| {
                    p.join("scene.json").is_file()
                        && !p
                            .file_name()
                            .is_some_and(|n| n.to_string_lossy().starts_with('.'))
                })
                .collect()
        })
        .unwrap_or_default();
    crate::import::sort_by_name(&mut out);
    out
}

/// The scene folders that `path` names: a dataset root's scenes (all, or
/// those of `split`: `train`, `val` or `test`), one scene folder, or a
/// folder of scene folders without `dataset.json` ([`child_scenes`]; no
/// splits). Errors name the path.
pub fn scene_folders(path: &Path, split: Option<&str>) -> Result<Vec<PathBuf>> {
    if is_dataset_root(path) {
        let idx = read_dataset_index(path)?;
        let names = match split {
            None => &idx.scenes,
            Some("train") => &idx.splits.train,
            Some("val") => &idx.splits.val,
            Some("test") => &idx.splits.test,
            Some(o) => {
                return Err(Error::invalid(
                    dataset_json(path),
                    "splits",
                    format!("--split {o}: expected train, val or test"),
                ))
            }
        };
        return Ok(names.iter().map(|n| path.join(n)).collect());
    }
    let (found, what) = if path.join("scene.json").is_file() {
        (vec![path.to_path_buf()], "a scene folder")
    } else {
        (child_scenes(path), "a folder of scene folders")
    };
    if found.is_empty() {
        if let Err(e) = fs::metadata(path) {
            return Err(Error::io(path, e));
        }
        return Err(Error::invalid(
            path,
            "(folder)",
            "neither a dataset root (dataset.json), a scene folder (scene.json), nor a folder \
             of scene folders",
        ));
    }
    if split.is_some() {
        return Err(Error::invalid(
            path,
            "(folder)",
            format!("--split needs a dataset root (dataset.json), but this is {what}"),
        ));
    }
    Ok(found)
}

/// Reads `dataset.json` and checks that the splits only name listed scenes.
pub fn read_dataset_index(root: &Path) -> Result<DatasetIndex> {
    let path = dataset_json(root);
    let idx: DatasetIndex = read_json(&path)?;
    if idx.format_version != crate::FORMAT_VERSION {
        return Err(Error::invalid(
            &path,
            "format_version",
            format!(
                "{} is not a version this reader knows ({})",
                idx.format_version,
                crate::FORMAT_VERSION
            ),
        ));
    }
    let mut seen = std::collections::HashSet::new();
    for (i, n) in idx.scenes.iter().enumerate() {
        // A scene is a folder of the root: `../x` or `/abs` would read (and
        // `mot track` would score) scenes from elsewhere.
        let plain = {
            let mut c = Path::new(n).components();
            matches!(
                (c.next(), c.next()),
                (Some(std::path::Component::Normal(_)), None)
            )
        };
        if !plain || n.contains(['/', '\\']) {
            return Err(Error::invalid(
                &path,
                format!("scenes[{i}]"),
                format!("`{n}` is not a folder name: scenes are folders of the dataset root"),
            ));
        }
        if !seen.insert(n) {
            return Err(Error::invalid(
                &path,
                format!("scenes[{i}]"),
                format!("scene `{n}` is listed twice"),
            ));
        }
    }
    // Each scene in at most one split: a scene in two would leak training
    // scenes into validation or testing.
    let mut split_of: std::collections::HashMap<&str, &str> = std::collections::HashMap::new();
    for (split, names) in [
        ("train", &idx.splits.train),
        ("val", &idx.splits.val),
        ("test", &idx.splits.test),
    ] {
        for (i, n) in names.iter().enumerate() {
            if !seen.contains(n) {
                return Err(Error::invalid(
                    &path,
                    format!("splits.{split}[{i}]"),
                    format!("scene `{n}` is not in `scenes`"),
                ));
            }
            if let Some(other) = split_of.insert(n, split) {
                return Err(Error::invalid(
                    &path,
                    format!("splits.{split}[{i}]"),
                    format!("scene `{n}` is also in splits.{other}"),
                ));
            }
        }
    }
    Ok(idx)
}

/// Writes `dataset.json` atomically.
pub fn write_dataset_index(root: &Path, idx: &DatasetIndex) -> Result<()> {
    write_json(&dataset_json(root), idx)
}

#[derive(Deserialize)]
struct Probe {
    num_frames: usize,
}

/// Whether a scene folder is complete: its `scene.json` exists and parses,
/// and its last frame's RGB image is there (`scene.json` is written last;
/// a folder of `motfront-gen sample`, which writes only `scene.json`, is
/// not a complete scene). Used by resumable writers to skip finished
/// scenes.
pub fn scene_is_complete(dir: &Path) -> bool {
    let p = dir.join("scene.json");
    p.is_file()
        && read_json::<Probe>(&p)
            .is_ok_and(|s| s.num_frames > 0 && SceneDir::new(dir).rgb(s.num_frames - 1).is_file())
}
