//! `imsl devsim` (serial device simulators on a pseudo-terminal, and the simulated Kinect's
//! fakenect dump) and `imsl import tum` (a TUM RGB-D dataset into a recording).

use crate::cli::{DevsimArgs, DevsimDevice, TumArgs};
use crate::tools::import::{Intrinsics, TumOptions};
use anyhow::{Context, Result};
use std::process::ExitCode;
use std::time::Instant;

/// Set by SIGINT or SIGTERM while `imsl devsim` runs.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn request_stop(_signal: libc::c_int) {
    STOP.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// `imsl devsim`: runs a device simulator on a pseudo-terminal until SIGINT or SIGTERM,
/// injecting the `--fault` schedule and the faults typed on standard input.
pub fn devsim(args: &DevsimArgs) -> Result<ExitCode> {
    use imsl_hw::devsim::serve::{
        AnySim, DeviceKind, FAULT_FORMS, ServeOptions, parse_fault, parse_timed_fault,
    };
    use std::io::{BufRead, Write};
    use std::sync::atomic::Ordering;
    use std::sync::mpsc::{self, RecvTimeoutError};
    use std::time::Duration;

    let kind = match args.device {
        DevsimDevice::Ptu => DeviceKind::Ptu,
        DevsimDevice::Grbl => DeviceKind::Grbl,
        DevsimDevice::Dynamixel => DeviceKind::Dynamixel,
        DevsimDevice::Kinect => {
            let Some(dir) = &args.dir else {
                anyhow::bail!("imsl devsim kinect DIR: give the folder to write the dump to");
            };
            crate::tools::devsim_kinect::command(dir, &args.world, args.frames, args.seed)?;
            return Ok(ExitCode::SUCCESS);
        }
    };
    if let Some(dir) = &args.dir {
        anyhow::bail!(
            "imsl devsim {}: unexpected argument {} (a folder is for kinect only)",
            kind.driver(),
            dir.display()
        );
    }
    let mut schedule = Vec::new();
    for f in &args.faults {
        schedule.push((parse_timed_fault(f).context("--fault")?, f.clone()));
    }
    schedule.sort_by_key(|(t, _)| t.after);
    let handler = request_stop as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
    let options = ServeOptions {
        link: args.link.clone(),
        dxl_id: args.id,
    };
    let sim = AnySim::spawn(kind, &options).context("starting the simulator")?;
    let target = std::fs::read_link(sim.path())
        .map(|t| format!(" (now {})", t.display()))
        .unwrap_or_default();
    let mut stdout = std::io::stdout();
    writeln!(
        stdout,
        "{} simulator on {}{target}; stop with Ctrl-C",
        kind.driver(),
        sim.path().display()
    )?;
    writeln!(stdout, "--actuator {}", sim.driver_name())?;
    writeln!(stdout, "type a fault to inject it: {FAULT_FORMS}")?;
    stdout.flush()?;

    let (lines_tx, lines) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if lines_tx.send(line).is_err() {
                break;
            }
        }
    });
    let start = Instant::now();
    let mut next = 0;
    let mut stdin_open = true;
    let result = (|| -> Result<()> {
        while !STOP.load(Ordering::SeqCst) {
            while let Some((timed, text)) = schedule.get(next)
                && start.elapsed() >= timed.after
            {
                sim.inject(timed.fault.clone())
                    .context("injecting a fault")?;
                writeln!(stdout, "injected {text}")?;
                stdout.flush()?;
                next += 1;
            }
            if !stdin_open {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
            match lines.recv_timeout(Duration::from_millis(50)) {
                Ok(line) if line.trim().is_empty() => {}
                Ok(line) => match parse_fault(&line) {
                    Ok(fault) => {
                        sim.inject(fault).context("injecting a fault")?;
                        writeln!(stdout, "injected {}", line.trim())?;
                        stdout.flush()?;
                    }
                    Err(e) => eprintln!("imsl devsim: {e}"),
                },
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => stdin_open = false,
            }
        }
        Ok(())
    })();
    sim.stop().context("stopping the simulator")?;
    result?;
    writeln!(stdout, "stopped")?;
    Ok(ExitCode::SUCCESS)
}

/// `imsl import tum`.
pub fn import_tum(args: &TumArgs) -> Result<ExitCode> {
    let options = TumOptions {
        intrinsics: Intrinsics::parse(&args.intrinsics, &args.dir)?,
        max_difference_s: args.max_difference,
        max_frames: args.max_frames,
    };
    let s = crate::tools::import::import_tum(&args.dir, &args.out, &options)?;
    println!(
        "imported {} frames ({}x{}, fx {} fy {} cx {} cy {}) from {} into {}{}",
        s.frames,
        s.width,
        s.height,
        s.intrinsics.fx,
        s.intrinsics.fy,
        s.intrinsics.cx,
        s.intrinsics.cy,
        args.dir.display(),
        args.out.display(),
        if s.unpaired > 0 {
            format!(
                "; {} colour images had no depth image within {} s",
                s.unpaired, args.max_difference
            )
        } else {
            String::new()
        }
    );
    Ok(ExitCode::SUCCESS)
}
