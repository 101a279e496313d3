//! Arbitrary bytes through both log importers, as an ArduPilot DataFlash
//! `.bin` and as a PX4 `.ulg`, with the default options: each gives a trace
//! with rows or an error with a message, never a panic.
//!
//! `import_bytes` turns a panic inside a parser into an error for its
//! callers; here the fuzzer's panic hook aborts first, so a panic anywhere
//! in the import is reported as the crash it is. Hangs and runaway memory
//! are caught by the limits the run is given (`-timeout`, `-rss_limit_mb`,
//! `-malloc_limit_mb`; see `.ci/fuzz`).

#![no_main]

use libfuzzer_sys::fuzz_target;
use multirotor_compass::host::import::{ImportOptions, LogFormat, import_bytes};

fuzz_target!(|data: &[u8]| {
    let opts = ImportOptions::default();
    for format in [LogFormat::DataFlash, LogFormat::Ulog] {
        match import_bytes(data, format, &opts) {
            Ok(trace) => assert!(!trace.rows.is_empty(), "{format:?}: a trace with no rows"),
            Err(e) => assert!(
                !e.message.is_empty(),
                "{format:?}: an error with no message"
            ),
        }
    }
});
