//! `imsl deploy systemd FILE`: writes the systemd units of a launch file's process set.

use crate::cli::SystemdArgs;
use crate::run::launch::plan::Launch;
use anyhow::{Context, Result};
use std::process::ExitCode;

/// `imsl deploy systemd FILE`.
pub fn deploy_systemd(args: &SystemdArgs) -> Result<ExitCode> {
    let launch = Launch::load(&args.file)?;
    let Some(name) = launch.run_name(args.run.as_deref()) else {
        anyhow::bail!(
            "{}: units need a fixed run name: give --run NAME or set run.name in the file",
            args.file.display()
        );
    };
    imsl_transport::validate_run_name(&name)?;
    let launch_path = std::fs::canonicalize(&args.file)
        .with_context(|| format!("resolving {}", args.file.display()))?;
    let exe = match &args.exe {
        Some(exe) => {
            std::path::absolute(exe).with_context(|| format!("resolving {}", exe.display()))?
        }
        None => std::env::current_exe().context("locating the imsl executable")?,
    };
    let units = crate::supervise::deploy::systemd_units(
        &launch,
        &name,
        &launch_path,
        &exe,
        args.user.as_deref(),
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for unit in &units {
        let path = args.out.join(&unit.name);
        crate::report::outputs::write_text(&path, &unit.text)?;
        println!("wrote {}", path.display());
    }
    println!(
        "install: sudo cp {}/imsl-{name}* /etc/systemd/system/ && sudo systemctl daemon-reload \
         && sudo systemctl enable --now {}",
        args.out.display(),
        crate::supervise::deploy::target_name(&name)
    );
    Ok(ExitCode::SUCCESS)
}
