//! CPU affinity and real-time scheduling of the calling service process (`sched_setaffinity`,
//! `sched_setscheduler`), applied at startup before any thread exists, so every thread the
//! service creates inherits them. The one affinity path: the cores come from the environment's
//! `IMSL_CPU_<SERVICE>` if it is set, else `--cpus`, else the launch file's `affinity`
//! ([`choose_affinity`]); all three are parsed by [`CpuSet`].

use crate::run::launch::plan::{CpuSet, SchedPolicy, Scheduling};

/// Why a placement could not be applied.
#[derive(Debug, thiserror::Error)]
pub enum PlacementError {
    /// The kernel refused the affinity (e.g. none of the cores is online).
    #[error("CPU affinity {cores}: {source}")]
    Affinity {
        cores: String,
        source: std::io::Error,
    },
    /// A required real-time priority is not permitted.
    #[error("scheduling {what} is required but not permitted: {why}")]
    Required { what: String, why: String },
}

/// The environment variable that pins `service` (upper-cased, `-` as `_`:
/// `IMSL_CPU_FEATURE_EXTRACTION`).
pub fn cpu_env_var(service: &str) -> String {
    format!(
        "IMSL_CPU_{}",
        service.to_ascii_uppercase().replace('-', "_")
    )
}

/// The cores a service is pinned to and the line that says why, if one is due: `env` is the
/// value of `var` (`IMSL_CPU_<SERVICE>`) if set, `planned` the cores of `--cpus` or the launch
/// file's `affinity` with where they came from. The environment wins (an operator's override on
/// one machine), and the line names both when it overrides a planned affinity. `Err`: the
/// variable is not a core list.
pub fn choose_affinity(
    var: &str,
    env: Option<&str>,
    planned: Option<(CpuSet, String)>,
) -> Result<(Option<CpuSet>, Option<String>), String> {
    let Some(value) = env else {
        return Ok((planned.map(|(cpus, _)| cpus), None));
    };
    let cpus = CpuSet::parse_list(value).map_err(|e| format!("{var}={value:?}: expected {e}"))?;
    let line = match planned {
        Some((p, from)) if p != cpus => format!(
            "{var}={value} overrides {from} (cores {}): pinned to cores {}",
            p.arg(),
            cpus.arg()
        ),
        _ => format!("pinned to cores {} by {var}", cpus.arg()),
    };
    Ok((Some(cpus), Some(line)))
}

/// Pins the calling process (its main thread, and every thread it creates later) to `cpus`.
pub fn apply_affinity(cpus: &CpuSet) -> Result<(), PlacementError> {
    // SAFETY: `cpu_set_t` is plain data; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &core in cpus.cores() {
        // SAFETY: `core` is at most MAX_CPU (1023), inside the 1024-bit set.
        unsafe { libc::CPU_SET(core, &mut set) };
    }
    // SAFETY: passes a valid set of the size given; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(PlacementError::Affinity {
            cores: cpus.arg(),
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Switches the calling process to `s`. `Ok(None)`: applied; `Ok(Some(warning))`: not
/// permitted and not required, so the process keeps the default scheduler and the warning
/// says why; `Err`: not permitted but required.
pub fn apply_scheduling(s: &Scheduling) -> Result<Option<String>, PlacementError> {
    let policy = match s.policy {
        SchedPolicy::Fifo => libc::SCHED_FIFO,
        SchedPolicy::Rr => libc::SCHED_RR,
    };
    let what = format!(
        "SCHED_{} priority {}",
        s.policy.name().to_uppercase(),
        s.priority
    );
    let param = libc::sched_param {
        sched_priority: i32::from(s.priority),
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 {
        return Ok(None);
    }
    let err = std::io::Error::last_os_error();
    let why = match err.raw_os_error() {
        Some(libc::EPERM) => format!(
            "not permitted ({}); it needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {} \
             (`ulimit -r`, limits.conf `rtprio`), or a systemd unit",
            err, s.priority
        ),
        _ => err.to_string(),
    };
    if s.required {
        Err(PlacementError::Required { what, why })
    } else {
        Ok(Some(format!(
            "{what} {why}; continuing with the default scheduler"
        )))
    }
}

/// The rtprio limit of the calling process (`RLIMIT_RTPRIO`, soft), for messages and tests.
pub fn rtprio_limit() -> u64 {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: writes into a valid rlimit.
    if unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut limit) } == 0 {
        limit.rlim_cur
    } else {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed_cores() -> Vec<usize> {
        // SAFETY: as in `apply_affinity`.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        // SAFETY: reads the calling thread's affinity into a valid set.
        let rc =
            unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
        assert_eq!(rc, 0);
        // SAFETY: reads bits of a valid set.
        (0..1024)
            .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
            .collect()
    }

    #[test]
    fn the_environment_overrides_the_planned_affinity_and_says_so() {
        let var = cpu_env_var("feature-extraction");
        assert_eq!(var, "IMSL_CPU_FEATURE_EXTRACTION");
        let planned = || {
            Some((
                CpuSet::parse_list("0").unwrap(),
                "the launch file's affinity".to_string(),
            ))
        };
        // No variable: the plan, silently.
        let (cpus, line) = choose_affinity(&var, None, planned()).unwrap();
        assert_eq!(cpus.unwrap().cores(), &[0]);
        assert_eq!(line, None);
        assert_eq!(choose_affinity(&var, None, None).unwrap(), (None, None));
        // The variable wins, with one line naming both.
        let (cpus, line) = choose_affinity(&var, Some("1-2"), planned()).unwrap();
        assert_eq!(cpus.unwrap().cores(), &[1, 2]);
        let line = line.unwrap();
        assert!(line.contains("IMSL_CPU_FEATURE_EXTRACTION=1-2"), "{line}");
        assert!(
            line.contains("overrides the launch file's affinity (cores 0)"),
            "{line}"
        );
        // Alone, or agreeing with the plan, it is still reported once.
        let (_, line) = choose_affinity(&var, Some("0"), None).unwrap();
        assert_eq!(
            line.unwrap(),
            "pinned to cores 0 by IMSL_CPU_FEATURE_EXTRACTION"
        );
        // A bad value names the variable and the expected form.
        let e = choose_affinity(&var, Some("3-1"), planned()).unwrap_err();
        assert!(
            e.starts_with("IMSL_CPU_FEATURE_EXTRACTION=\"3-1\": expected"),
            "{e}"
        );
    }

    #[test]
    fn core_lists_parse() {
        let cores = |t: &str| CpuSet::parse_list(t).map(|c| c.cores().to_vec());
        assert_eq!(cores("1"), Ok(vec![1]));
        assert_eq!(cores("0, 2"), Ok(vec![0, 2]));
        assert_eq!(cores("1-3,0"), Ok(vec![0, 1, 2, 3]));
        assert_eq!(cores("3,1"), Ok(vec![1, 3]));
        for bad in [
            "", "x", "3-1", "-1", "1-", "99999", "0-99999", "1-3,2", "0,0",
        ] {
            assert!(cores(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn pinning_a_thread_restricts_it_to_the_cores() {
        // A thread of its own, so the test process keeps its affinity.
        std::thread::spawn(|| {
            let first = allowed_cores()[0];
            let cpus = CpuSet::parse_arg(&first.to_string()).unwrap();
            apply_affinity(&cpus).unwrap();
            assert_eq!(allowed_cores(), vec![first]);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn pinning_to_an_absent_core_is_an_error_naming_it() {
        std::thread::spawn(|| {
            let cpus = CpuSet::parse_arg("1023").unwrap();
            let e = apply_affinity(&cpus).unwrap_err();
            assert!(e.to_string().contains("1023"), "{e}");
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_priority_is_applied_or_refused_with_a_one_line_reason() {
        // A thread of its own, so the test process keeps the default scheduler.
        std::thread::spawn(|| {
            let mut s = Scheduling::parse_arg("fifo:1").unwrap();
            match apply_scheduling(&s).unwrap() {
                // SAFETY: queries the calling thread's policy.
                None => assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_FIFO),
                Some(warning) => {
                    assert!(warning.contains("SCHED_FIFO priority 1"), "{warning}");
                    assert!(warning.contains("continuing"), "{warning}");
                    assert!(!warning.contains('\n'));
                    s.required = true;
                    let e = apply_scheduling(&s).unwrap_err();
                    assert!(e.to_string().contains("required"), "{e}");
                }
            }
        })
        .join()
        .unwrap();
    }
}
