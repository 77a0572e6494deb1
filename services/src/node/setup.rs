//! What `imsl node` runs, resolved from its options: the validated run (from a launch file or a
//! run folder's `run.json`), the run folder, where a deployed learner writes the outputs, and
//! the service's placement.

use crate::node::placement::{
    PlacementError, apply_affinity, apply_scheduling, choose_affinity, cpu_env_var,
};
use crate::run::config::{Run, load_run};
use crate::run::launch::plan::{CpuSet, Launch, Scheduling};
use crate::run::service::Service;
use std::path::PathBuf;

/// The options of `imsl node SERVICE` (see its `--help`).
#[derive(Clone, Debug)]
pub struct NodeOptions {
    pub service: Service,
    pub dir: Option<PathBuf>,
    pub run: Option<String>,
    pub launch: Option<PathBuf>,
    pub driver: Option<String>,
    pub cpus: Option<String>,
    pub sched: Option<String>,
    pub out: Option<PathBuf>,
    /// The host of a split run the service runs on (its iceoryx2 domain).
    pub host: Option<String>,
}

/// What `imsl node` runs: the validated run, its run folder, where the learner writes the run's
/// outputs (if it does), and the placement of the service.
pub struct NodeSetup {
    pub run: Run,
    pub dir: PathBuf,
    /// `--out`, else the launch file's `run.out`; `None` for a supervised service.
    pub out: Option<PathBuf>,
    pub affinity: Option<CpuSet>,
    pub scheduling: Option<Scheduling>,
    /// Said once when the service is placed: the cores `IMSL_CPU_<SERVICE>` pins it to, and
    /// the planned affinity it overrides.
    pub affinity_note: Option<String>,
}

impl NodeSetup {
    /// From `imsl node` arguments: with `--launch FILE` the run comes from the launch file
    /// (named by `--run` or the file) and the folder defaults to the file's `<out>/.imsl`;
    /// without, from `--dir DIR/run.json` (whose name `--run` must match if given).
    pub fn resolve(args: &NodeOptions) -> anyhow::Result<NodeSetup> {
        use anyhow::{Context, bail};
        let (run, dir, out, mut planned, mut scheduling) = match &args.launch {
            Some(file) => {
                let launch = Launch::load(file)?;
                let Some(name) = launch.run_name(args.run.as_deref()) else {
                    bail!(
                        "{}: the run needs a name: give --run NAME or set run.name in the file",
                        file.display()
                    );
                };
                let run = launch.run(&name)?;
                let dir = args.dir.clone().unwrap_or_else(|| launch.run_dir());
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating the run folder {}", dir.display()))?;
                let plan = launch.plan(args.service);
                let out = args.out.clone().unwrap_or_else(|| launch.out.clone());
                let planned = plan.affinity.clone().map(|cpus| {
                    let from = format!(
                        "the launch file's services.{}.affinity",
                        args.service.name()
                    );
                    (cpus, from)
                });
                (run, dir, Some(out), planned, plan.scheduling)
            }
            None => {
                let Some(dir) = args.dir.clone() else {
                    bail!("give --dir RUN_DIR or --launch FILE");
                };
                let run = load_run(&dir)?;
                if let Some(name) = &args.run
                    && *name != run.spec.run
                {
                    bail!(
                        "--run {name}: the run folder {} belongs to run {}",
                        dir.display(),
                        run.spec.run
                    );
                }
                (run, dir, args.out.clone(), None, None)
            }
        };
        if let Some(cpus) = &args.cpus {
            let set = CpuSet::parse_arg(cpus).map_err(anyhow::Error::msg)?;
            planned = Some((set, format!("--cpus {cpus}")));
        }
        let var = cpu_env_var(args.service.name());
        let env = std::env::var_os(&var).map(|v| v.to_string_lossy().into_owned());
        let (affinity, affinity_note) =
            choose_affinity(&var, env.as_deref(), planned).map_err(anyhow::Error::msg)?;
        if let Some(sched) = &args.sched {
            scheduling = Some(Scheduling::parse_arg(sched).map_err(anyhow::Error::msg)?);
        }
        Ok(NodeSetup {
            run,
            dir,
            out,
            affinity,
            scheduling,
            affinity_note,
        })
    }

    /// Applies the affinity and scheduling to this process; a warning goes to `log`. `Err`: the
    /// service must not run (a required priority is not permitted, or no core is usable).
    pub fn apply_placement(&self, log: &mut dyn FnMut(&str)) -> Result<(), PlacementError> {
        if let Some(cpus) = &self.affinity {
            apply_affinity(cpus)?;
        }
        if let Some(note) = &self.affinity_note {
            log(note);
        }
        if let Some(s) = &self.scheduling
            && let Some(warning) = apply_scheduling(s)?
        {
            log(&warning);
        }
        Ok(())
    }
}
