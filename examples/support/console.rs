//! What the host tools share about their output: lines to a terminal or a
//! pipe that may close, files that appear whole or not at all, and an exit
//! status that is never a panic's.
//!
//! A reader that goes away (`tool | head`, `tool | true`) ends the printing,
//! quietly: the tool still finishes its output files and exits 0, as
//! `println!` (which panics on a closed pipe) would not let it.

use std::fmt;
use std::io::{self, Write};
use std::path::Path;
use std::process::ExitCode;

/// Prints a line to a [`Say`] (`say!(out, "x = {x}")`).
macro_rules! say {
    ($to:expr, $($arg:tt)*) => {
        $to.line(format_args!($($arg)*))
    };
}

/// A line printer that stops at its first failed write (a closed pipe, most
/// often) instead of panicking: the tool's work goes on, unprinted.
pub struct Say<'a> {
    w: &'a mut dyn Write,
    open: bool,
}

impl<'a> Say<'a> {
    /// Prints to `w`.
    pub fn new(w: &'a mut dyn Write) -> Self {
        Self { w, open: true }
    }

    /// One line; nothing once a write has failed.
    pub fn line(&mut self, args: fmt::Arguments<'_>) {
        if self.open && writeln!(self.w, "{args}").is_err() {
            // Nothing can be said about it: the channel to say it on is gone.
            self.open = false;
        }
    }
}

/// Runs a tool's `main` on the process's arguments and streams. A panic (a
/// bug) becomes exit status 70 with a message, not the 101 a panic gives.
pub fn run_tool(
    name: &str,
    tool: impl FnOnce(Vec<String>, &mut dyn Write, &mut dyn Write) -> u8,
) -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let code = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        tool(args, &mut io::stdout().lock(), &mut io::stderr().lock())
    }))
    .unwrap_or_else(|_| {
        let _ = writeln!(io::stderr(), "{name}: internal error (a bug), see above");
        70
    });
    ExitCode::from(code)
}

/// Whether a file can be made at `path`: its directory exists. Checked before
/// any work, so that a bad path fails the tool before it has written
/// anything else.
pub fn check_writable(path: &str) -> Result<(), String> {
    let p = Path::new(path);
    if p.is_dir() {
        return Err(format!("{path}: is a directory"));
    }
    let dir = match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(format!(
            "{path}: cannot write there: no directory {}",
            dir.display()
        ));
    }
    Ok(())
}

/// Writes a file whole or not at all: into a temporary file beside it, then
/// renamed over `path`, so that a failure part way leaves no file that looks
/// complete. Errors name `path`.
pub fn write_file(
    path: &str,
    fill: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<(), String> {
    check_writable(path)?;
    let p = Path::new(path);
    let name = p
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = p.with_file_name(format!(".{name}.{}.part", std::process::id()));
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut w = io::BufWriter::new(file);
        fill(&mut w)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, p)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("{path}: {e}")
    })
}
