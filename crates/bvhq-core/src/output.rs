//! Writing output files without destroying anything on the way.
//!
//! [`write_file`] is how every bvhq output is written (tree, ray and hit files, JSON reports,
//! the study's store):
//! - a regular file (or a new one) is written to a temporary file beside it and renamed over
//!   it, so that readers never see a half-written file and a failed write leaves the old
//!   contents in place; an existing file's permissions are kept;
//! - a symbolic link is followed: the file it points to is replaced (atomically, beside that
//!   file) and the link itself stays a link;
//! - a special file (a character device such as `/dev/null`, a FIFO, a socket) is opened and
//!   written directly, because renaming over it would replace the device node with a regular
//!   file; so is a path to an open descriptor (`/dev/stdout`, `/dev/fd/N`, `/proc/…`), whose
//!   links the kernel resolves (to a pipe, a terminal, or the file the shell redirected to);
//! - a directory is refused.
//!
//! Every error names the path. [`refuse_input_as_output`] is the check commands make before
//! writing: an output path that is one of the command's inputs (the same path, a link to it,
//! or a hard link to the same inode) is refused as bad input naming both.

use crate::InputError;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Symbolic links followed before giving up (the kernel's limit is 40).
const MAX_LINKS: usize = 40;

fn named(path: &Path, what: &str, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {what}: {e}", path.display()))
}

/// Follows `path` through symbolic links to the file they name (which need not exist).
/// Relative link targets are resolved against the link's folder.
pub fn resolve_links(path: &Path) -> io::Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_LINKS {
        match fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = fs::read_link(&p).map_err(|e| named(path, "cannot read the link", e))?;
                p = if target.is_absolute() { target } else { p.parent().map(|d| d.join(&target)).unwrap_or(target) };
            }
            _ => return Ok(p),
        }
    }
    Err(io::Error::other(format!("{}: more than {MAX_LINKS} symbolic links to follow", path.display())))
}

/// Paths that name an open descriptor rather than a file: `/dev/stdout`, `/dev/stderr`,
/// `/dev/fd/N`, anything under `/proc`.
fn is_descriptor_path(path: &Path) -> bool {
    path.starts_with("/proc")
        || path.starts_with("/dev/fd")
        || path.starts_with("/dev/stdout")
        || path.starts_with("/dev/stderr")
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path`: atomically for regular files (through symbolic links), directly
/// for devices and FIFOs (module header). The error names `path`.
pub fn write_file(path: &Path, bytes: &[u8]) -> io::Result<()> {
    if path.as_os_str().is_empty() {
        return Err(io::Error::new(io::ErrorKind::InvalidInput, "empty output path"));
    }
    // the kernel's view first: it also resolves /proc's links to pipes and terminals
    let existing = match fs::metadata(path) {
        Ok(m) => Some(m),
        Err(e) if e.kind() == io::ErrorKind::NotFound => None,
        Err(e) => return Err(named(path, "cannot write", e)),
    };
    if let Some(m) = &existing {
        if m.is_dir() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{}: cannot write: is a directory", path.display()),
            ));
        }
        if !m.is_file() || is_descriptor_path(path) {
            // a device, FIFO, socket or open descriptor: write into it, never replace it
            let mut f = fs::OpenOptions::new()
                .write(true)
                .truncate(m.is_file())
                .open(path)
                .map_err(|e| named(path, "cannot open", e))?;
            return f.write_all(bytes).and_then(|()| f.flush()).map_err(|e| named(path, "cannot write", e));
        }
    }
    // an existing file through its links as the kernel resolves them; a new one (perhaps
    // behind a dangling link) by following the links by hand
    let target = match &existing {
        Some(_) => fs::canonicalize(path).map_err(|e| named(path, "cannot resolve", e))?,
        None => resolve_links(path)?,
    };
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let fname = target.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
    let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!(".{fname}.tmp{}.{n}", std::process::id()));
    let result = (|| -> io::Result<()> {
        let mut f = fs::OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        if let Some(m) = &existing {
            f.set_permissions(m.permissions())?;
        }
        drop(f);
        fs::rename(&tmp, &target)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(named(path, "cannot write", e));
    }
    Ok(())
}

/// The canonical path of `p`, also when `p` does not exist yet (its folder is canonicalised and
/// the name appended); `None` when not even the folder exists.
fn canonical(p: &Path) -> Option<PathBuf> {
    if let Ok(c) = fs::canonicalize(p) {
        return Some(c);
    }
    let target = resolve_links(p).ok()?;
    let name = target.file_name()?;
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(fs::canonicalize(dir).ok()?.join(name))
}

/// True when `a` and `b` name the same file: the same canonical path, or (for existing files)
/// the same device and inode, which also catches hard links.
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(ma), Ok(mb)) = (fs::metadata(a), fs::metadata(b)) {
            return ma.dev() == mb.dev() && ma.ino() == mb.ino();
        }
    }
    match (canonical(a), canonical(b)) {
        (Some(ca), Some(cb)) => ca == cb,
        _ => false,
    }
}

/// Refuses an output that is one of `inputs` (or a link to one): an [`InputError`] naming the
/// output and the input. Special files (`/dev/stdout`, FIFOs) are never refused: writing to
/// them cannot destroy an input file.
pub fn refuse_input_as_output(output: &Path, inputs: &[&Path]) -> Result<(), InputError> {
    if fs::metadata(output).map(|m| !m.is_file() && !m.is_dir()).unwrap_or(false) {
        return Ok(());
    }
    // `/dev/stdout` redirected to an input file is caught by the inode comparison below
    for input in inputs {
        if same_file(output, input) {
            return Err(InputError::new(
                output.display().to_string(),
                format!("is the input file {}; refusing to overwrite an input", input.display()),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_new_and_replaces_regular_files_without_leftovers() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        write_file(&p, b"one").unwrap();
        write_file(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
    }

    #[cfg(unix)]
    #[test]
    fn writes_through_a_symlink_and_keeps_the_link() {
        let d = tempfile::tempdir().unwrap();
        let sub = d.path().join("sub");
        fs::create_dir(&sub).unwrap();
        let target = sub.join("real.txt");
        fs::write(&target, b"old").unwrap();
        let link = d.path().join("link.txt");
        std::os::unix::fs::symlink("sub/real.txt", &link).unwrap();
        write_file(&link, b"new").unwrap();
        assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link was replaced");
        assert_eq!(fs::read(&target).unwrap(), b"new");
        // a dangling link is written through too
        let dangling = d.path().join("dangling.txt");
        std::os::unix::fs::symlink(sub.join("new.txt"), &dangling).unwrap();
        write_file(&dangling, b"x").unwrap();
        assert!(fs::symlink_metadata(&dangling).unwrap().file_type().is_symlink());
        assert_eq!(fs::read(sub.join("new.txt")).unwrap(), b"x");
        // a link loop is an error naming the path, not a hang
        let l1 = d.path().join("l1");
        std::os::unix::fs::symlink(d.path().join("l2"), &l1).unwrap();
        std::os::unix::fs::symlink(&l1, d.path().join("l2")).unwrap();
        assert!(write_file(&l1, b"x").unwrap_err().to_string().contains("l1"));
    }

    #[cfg(unix)]
    #[test]
    fn keeps_permissions_of_the_replaced_file() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.txt");
        fs::write(&p, b"old").unwrap();
        fs::set_permissions(&p, fs::Permissions::from_mode(0o640)).unwrap();
        write_file(&p, b"new").unwrap();
        assert_eq!(fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o640);
    }

    #[cfg(unix)]
    #[test]
    fn writes_into_devices_and_fifos_without_replacing_them() {
        use std::os::unix::fs::FileTypeExt;
        write_file(Path::new("/dev/null"), b"discarded").unwrap();
        assert!(fs::metadata("/dev/null").unwrap().file_type().is_char_device());
        let d = tempfile::tempdir().unwrap();
        let fifo = d.path().join("pipe");
        let status = std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo runs");
        assert!(status.success());
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || fs::read(&fifo).unwrap())
        };
        write_file(&fifo, b"through the pipe").unwrap();
        assert_eq!(reader.join().unwrap(), b"through the pipe");
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO was replaced");
    }

    #[test]
    fn errors_name_the_path() {
        let d = tempfile::tempdir().unwrap();
        let missing = d.path().join("nodir").join("x.json");
        let e = write_file(&missing, b"x").unwrap_err().to_string();
        assert!(e.contains(&missing.display().to_string()), "{e}");
        let e = write_file(d.path(), b"x").unwrap_err().to_string();
        assert!(e.contains(&d.path().display().to_string()) && e.contains("directory"), "{e}");
    }

    #[test]
    fn refuses_an_input_as_output_by_path_link_and_inode() {
        let d = tempfile::tempdir().unwrap();
        let input = d.path().join("in.ply");
        fs::write(&input, b"mesh").unwrap();
        let other = d.path().join("out.ply");
        assert!(refuse_input_as_output(&other, &[&input]).is_ok());
        let e = refuse_input_as_output(&input, &[&input]).unwrap_err().to_string();
        assert!(e.contains("in.ply") && e.contains("input"), "{e}");
        // the same file through another spelling of its path
        let dotted = d.path().join(".").join("in.ply");
        assert!(refuse_input_as_output(&dotted, &[&input]).is_err());
        #[cfg(unix)]
        {
            let link = d.path().join("link.ply");
            std::os::unix::fs::symlink(&input, &link).unwrap();
            assert!(refuse_input_as_output(&link, &[&input]).is_err());
            let hard = d.path().join("hard.ply");
            fs::hard_link(&input, &hard).unwrap();
            assert!(refuse_input_as_output(&hard, &[&input]).is_err());
            // a device is never an input's file
            assert!(refuse_input_as_output(Path::new("/dev/null"), &[&input]).is_ok());
        }
    }
}
