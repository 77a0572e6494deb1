//! CPU pinning of a service process: `IMSL_CPU_<SERVICE>=CORES` in a service's environment
//! (service name upper-cased, `-` as `_`, e.g. `IMSL_CPU_FEATURE_EXTRACTION=1`; cores as
//! `0`, `0,1` or `0-3`) restricts the process to those cores with `sched_setaffinity`. Launch
//! code can call [`pin_to_cores`] directly.

/// Why pinning failed.
#[derive(Debug, thiserror::Error)]
pub enum AffinityError {
    #[error("{var}={value:?}: expected core numbers like 0, 0,1 or 0-3 (each below {max})")]
    Parse {
        var: String,
        value: String,
        max: usize,
    },
    #[error("pinning to cores {cores:?}: {source}")]
    Set {
        cores: Vec<usize>,
        source: std::io::Error,
    },
}

/// The environment variable that pins `service`.
pub fn cpu_env_var(service: &str) -> String {
    format!(
        "IMSL_CPU_{}",
        service.to_ascii_uppercase().replace('-', "_")
    )
}

/// Parses a core list: `0`, `0,2`, `1-3`, combinations of them.
pub fn parse_cores(text: &str) -> Option<Vec<usize>> {
    let max = libc::CPU_SETSIZE as usize;
    let mut cores = Vec::new();
    for part in text.split(',').map(str::trim) {
        let (lo, hi): (usize, usize) = match part.split_once('-') {
            Some((a, b)) => (a.trim().parse().ok()?, b.trim().parse().ok()?),
            None => {
                let c = part.parse().ok()?;
                (c, c)
            }
        };
        if lo > hi || hi >= max {
            return None;
        }
        cores.extend(lo..=hi);
    }
    cores.sort_unstable();
    cores.dedup();
    Some(cores)
}

/// Restricts the calling thread, and the threads it creates afterwards, to `cores`; called at
/// the start of a service process, before any thread exists, it pins the whole service.
pub fn pin_to_cores(cores: &[usize]) -> Result<(), AffinityError> {
    // SAFETY: `set` is a plain bit set; CPU_ZERO/CPU_SET only write inside it, every core is
    // below CPU_SETSIZE (checked by the caller's parse or here), and sched_setaffinity reads it.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        for &c in cores {
            if c >= libc::CPU_SETSIZE as usize {
                return Err(AffinityError::Set {
                    cores: cores.to_vec(),
                    source: std::io::Error::from_raw_os_error(libc::EINVAL),
                });
            }
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(AffinityError::Set {
            cores: cores.to_vec(),
            source: std::io::Error::last_os_error(),
        })
    }
}

/// Pins this process as `IMSL_CPU_<SERVICE>` asks, if it is set; returns the cores.
pub fn pin_from_env(service: &str) -> Result<Option<Vec<usize>>, AffinityError> {
    let var = cpu_env_var(service);
    let Some(value) = std::env::var_os(&var) else {
        return Ok(None);
    };
    let value = value.to_string_lossy().into_owned();
    let cores = parse_cores(&value).ok_or_else(|| AffinityError::Parse {
        var: var.clone(),
        value: value.clone(),
        max: libc::CPU_SETSIZE as usize,
    })?;
    pin_to_cores(&cores)?;
    Ok(Some(cores))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn core_lists_parse() {
        assert_eq!(parse_cores("1"), Some(vec![1]));
        assert_eq!(parse_cores("0, 2"), Some(vec![0, 2]));
        assert_eq!(parse_cores("1-3,0,2"), Some(vec![0, 1, 2, 3]));
        for bad in ["", "x", "3-1", "-1", "99999"] {
            assert_eq!(parse_cores(bad), None, "{bad}");
        }
        assert_eq!(
            cpu_env_var("feature-extraction"),
            "IMSL_CPU_FEATURE_EXTRACTION"
        );
    }

    #[test]
    fn pinning_a_thread_restricts_it() {
        // In a thread of its own, so the test process keeps its affinity.
        std::thread::spawn(|| {
            pin_to_cores(&[0]).unwrap();
            // SAFETY: sched_getcpu has no preconditions.
            assert_eq!(unsafe { libc::sched_getcpu() }, 0);
        })
        .join()
        .unwrap();
    }
}
