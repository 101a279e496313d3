//! The import options the `import` and `replay` examples share.

use multirotor_compass::host::import::{FlightChoice, ImportOptions, ImportReport, Px4Mag};

/// What the options do, for the usage lines.
pub const HELP: &str =
    "  --mag N          compass instance, 0-based (default: the one the estimator used)
  --flight K|all   the K-th flight of the log, 1-based, or the whole log (default: the
                   whole log when it holds one flight, the longest when it holds several;
                   a flight is an armed stretch, or, with no arming logged, a stretch of
                   the motors at flying power; the flights found are listed on stderr)
  --from S --to S  a window in log time, seconds since boot
  --declination D  declination to write, degrees (default: the log's)
  --motors N       motor count, when the log does not say
  --px4-mag raw|calibrated   PX4: sensor_mag rotated to body (default) or vehicle_magnetometer";

/// Takes the import options out of `args`, leaving the rest in order.
pub fn take_import_options(args: &mut Vec<String>) -> Result<ImportOptions, String> {
    let mut opts = ImportOptions::default();
    let mut rest = Vec::new();
    let mut it = std::mem::take(args).into_iter();
    while let Some(a) = it.next() {
        let known = [
            "--mag",
            "--flight",
            "--from",
            "--to",
            "--declination",
            "--motors",
            "--px4-mag",
        ];
        if !known.contains(&a.as_str()) {
            rest.push(a);
            continue;
        }
        let v = it.next().ok_or_else(|| format!("{a} needs a value"))?;
        let num = |v: &str| {
            v.parse::<f64>()
                .map_err(|_| format!("{a}: not a number: {v}"))
        };
        let count = |v: &str| {
            v.parse::<usize>()
                .map_err(|_| format!("{a}: not a count: {v}"))
        };
        match a.as_str() {
            "--mag" => opts.mag = Some(count(&v)?),
            "--flight" => {
                opts.flight = match v.as_str() {
                    "all" => FlightChoice::WholeLog,
                    _ => match count(&v)? {
                        0 => return Err("--flight: flights count from 1".into()),
                        k => FlightChoice::Number(k),
                    },
                }
            }
            "--from" => opts.from_s = Some(num(&v)?),
            "--to" => opts.to_s = Some(num(&v)?),
            "--declination" => opts.declination_rad = Some(num(&v)?.to_radians()),
            "--motors" => opts.motors = Some(count(&v)?),
            _ => {
                opts.px4_mag = match v.as_str() {
                    "raw" => Px4Mag::Raw,
                    "calibrated" => Px4Mag::Calibrated,
                    _ => return Err(format!("--px4-mag: raw or calibrated, not {v}")),
                }
            }
        }
    }
    *args = rest;
    Ok(opts)
}

/// Prints to stderr what an import found: the flights and which was taken,
/// the samples dropped as implausible, and the notes on the file.
pub fn report(err: &mut super::console::Say, tool: &str, r: &ImportReport) {
    if r.flights.is_empty() {
        say!(
            err,
            "{tool}: no flight found (no arming state logged, and the motors never reach flying power)"
        );
    } else {
        say!(
            err,
            "{tool}: {} flight(s) in the log (from {}; log time):",
            r.flights.len(),
            r.flights_from
        );
        for (i, f) in r.flights.iter().enumerate() {
            say!(
                err,
                "  {}: {:.1} s to {:.1} s ({:.1} s){}",
                i + 1,
                f.start_s,
                f.end_s,
                f.duration_s(),
                if r.flight_taken == Some(i + 1) {
                    "  <- taken"
                } else {
                    ""
                }
            );
        }
    }
    say!(err, "{tool}: taken: {}", r.taken_because);
    if r.dropped_total() > 0 {
        let each: Vec<String> = r.dropped.iter().map(|(k, v)| format!("{k}: {v}")).collect();
        say!(
            err,
            "{tool}: {} implausible samples dropped ({})",
            r.dropped_total(),
            each.join("; ")
        );
    }
    for n in &r.notes {
        say!(err, "{tool}: note: {n}");
    }
}
