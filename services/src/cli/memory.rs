//! How much memory a command may still take: the process's address-space and data-size
//! limits, its cgroup's limit, and the machine's available memory (Linux).

use std::fs;

/// Address space each thread takes besides the data (its stack, guard page and thread-local
/// state), counted generously; glibc's per-thread malloc arenas fall back to the main one
/// when the address-space limit refuses them.
const PER_THREAD_BYTES: u64 = 8 << 20;

/// The least of the limits on further allocation, with the name of that limit, if `need` bytes
/// exceed it; `None` when `need` fits (or no limit can be read).
pub fn available(need: u64) -> Option<(u64, &'static str)> {
    let (free, what) = limits().into_iter().min_by_key(|l| l.0)?;
    (need > free).then_some((free, what))
}

/// Bytes as a short human figure (MiB below 1 GiB, GiB with one decimal above).
pub fn human(bytes: u64) -> String {
    const GIB: f64 = (1u64 << 30) as f64;
    if bytes >= 1 << 30 {
        format!("{:.1} GiB", bytes as f64 / GIB)
    } else {
        format!("{} MiB", bytes.div_ceil(1 << 20))
    }
}

/// Every limit that applies: bytes still available and what sets it.
fn limits() -> Vec<(u64, &'static str)> {
    let mut out = Vec::new();
    // SAFETY: sysconf has no preconditions.
    let page = u64::try_from(unsafe { libc::sysconf(libc::_SC_PAGESIZE) }).unwrap_or(4096);
    // /proc/self/statm: size resident shared text lib data dt, in pages.
    let statm: Vec<u64> = fs::read_to_string("/proc/self/statm")
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|v| v.parse().ok())
        .collect();
    let threads = rayon::current_num_threads() as u64 + 1;
    for (resource, used, name) in [
        (
            libc::RLIMIT_AS,
            statm.first(),
            "address-space limit, ulimit -v",
        ),
        (
            libc::RLIMIT_DATA,
            statm.get(5),
            "data-size limit, ulimit -d",
        ),
    ] {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `lim` is a valid rlimit to write into.
        if unsafe { libc::getrlimit(resource, &mut lim) } == 0
            && lim.rlim_cur != libc::RLIM_INFINITY
        {
            let used = used.copied().unwrap_or(0) * page + threads * PER_THREAD_BYTES;
            out.push((lim.rlim_cur.saturating_sub(used), name));
        }
    }
    if let Some(free) = cgroup_free() {
        out.push((free, "memory limit of this process's cgroup"));
    }
    let meminfo = fs::read_to_string("/proc/meminfo").unwrap_or_default();
    if let Some(kb) = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    {
        out.push((kb * 1024, "machine's available memory"));
    }
    out
}

/// A cgroup v2 memory limit minus the cgroup's current use.
fn cgroup_free() -> Option<u64> {
    let cgroup = fs::read_to_string("/proc/self/cgroup").ok()?;
    let path = cgroup.lines().find_map(|l| l.strip_prefix("0::"))?;
    let dir = format!("/sys/fs/cgroup{}", path.trim());
    let max: u64 = fs::read_to_string(format!("{dir}/memory.max"))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    let current: u64 = fs::read_to_string(format!("{dir}/memory.current"))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    Some(max.saturating_sub(current))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_short_and_limits_are_read() {
        assert_eq!(human(5 << 20), "5 MiB");
        assert_eq!(human(1), "1 MiB");
        assert_eq!(human(3 << 29), "1.5 GiB");
        // The machine's available memory is always among the limits on Linux.
        assert!(limits().iter().any(|l| l.1 == "machine's available memory"));
        assert_eq!(available(0), None);
        assert!(available(u64::MAX).is_some());
    }
}
