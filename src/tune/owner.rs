//! Who runs a trial, and whether that process is still alive.
//!
//! A RUNNING trial whose process died (killed, out of memory, machine rebooted) would otherwise
//! stay RUNNING forever and, since RUNNING trials count towards a study's trial budget, silently
//! take the place of a finished one. A study therefore records its owner as (host, pid, token)
//! and, on open and on every `ask`, marks the RUNNING trials of dead owners FAILED.
//!
//! The pid alone is not enough: pids are reused. The token pins one process incarnation:
//! the boot id (changes on reboot), the pid namespace (two containers can share a host name) and
//! the process start time in clock ticks since boot (from `/proc/<pid>/stat`). A process counts
//! as dead only when we can be sure: same host name, and either another boot, or the same boot
//! and pid namespace with no process of that pid and start time (or a zombie). Anything else
//! (another host, another container, no `/proc`) is left alone: wrongly failing a live trial
//! would throw away its result, while a stale RUNNING trial can still be cleared by hand
//! ([`crate::tune::Study::fail_stale`]).

use std::fs;

/// The identity of a process as stored with its trials.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ProcessId {
    pub host: String,
    pub pid: u32,
    /// `boot_id/pidns/start_ticks`; empty where `/proc` is unavailable.
    pub token: String,
}

/// What we can tell about a recorded owner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Liveness {
    Alive,
    Dead,
    /// Another host or namespace, or no way to check: assume it is working.
    Unknown,
}

fn read_trimmed(path: &str) -> Option<String> {
    fs::read_to_string(path).ok().map(|s| s.trim().to_owned()).filter(|s| !s.is_empty())
}

/// The host name (kernel's, as `hostname` prints it), or "unknown".
pub(crate) fn host_name() -> String {
    read_trimmed("/proc/sys/kernel/hostname")
        .or_else(|| read_trimmed("/etc/hostname"))
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".to_owned())
}

fn boot_id() -> Option<String> {
    read_trimmed("/proc/sys/kernel/random/boot_id")
}

fn pid_namespace() -> Option<String> {
    fs::read_link("/proc/self/ns/pid").ok().map(|p| p.to_string_lossy().into_owned())
}

/// (state, start time in ticks since boot) from `/proc/<pid>/stat`. The command name (field 2)
/// may contain spaces and parentheses, so fields are counted from the last ')'.
fn stat_of(pid: u32) -> Option<(char, u64)> {
    parse_stat(&fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

fn parse_stat(s: &str) -> Option<(char, u64)> {
    let rest = &s[s.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After ')': field 3 (state) is index 0, field 22 (starttime) is index 19.
    let state = fields.first()?.chars().next()?;
    let start = fields.get(19)?.parse().ok()?;
    Some((state, start))
}

fn token_for(pid: u32) -> String {
    // Without a boot id or start time there is nothing safe to compare. An unreadable pid
    // namespace (some sandboxes hide it) reads as "-" on both sides.
    let ns = pid_namespace().unwrap_or_else(|| "-".to_owned());
    match (boot_id(), stat_of(pid)) {
        (Some(b), Some((_, start))) => format!("{b}/{ns}/{start}"),
        _ => String::new(),
    }
}

/// This process.
pub(crate) fn current() -> ProcessId {
    let pid = std::process::id();
    ProcessId { host: host_name(), pid, token: token_for(pid) }
}

/// Splits a token into (boot id, pid namespace, start ticks).
fn parse_token(t: &str) -> Option<(&str, &str, u64)> {
    let mut it = t.splitn(3, '/');
    let boot = it.next()?;
    let ns = it.next()?;
    let start = it.next()?.parse().ok()?;
    Some((boot, ns, start))
}

/// Whether the recorded owner `(host, pid, token)` is alive, judged from process `me`.
pub(crate) fn liveness(me: &ProcessId, host: &str, pid: u32, token: &str) -> Liveness {
    if host != me.host {
        return Liveness::Unknown;
    }
    let (Some((my_boot, my_ns, _)), Some((boot, ns, start))) = (parse_token(&me.token), parse_token(token)) else {
        return Liveness::Unknown;
    };
    if boot != my_boot {
        // Same machine, booted since: every process of the old boot is gone.
        return Liveness::Dead;
    }
    if ns != my_ns {
        return Liveness::Unknown;
    }
    match stat_of(pid) {
        None => Liveness::Dead,
        Some((state, _)) if state == 'Z' || state == 'X' => Liveness::Dead,
        Some((_, s)) if s != start => Liveness::Dead, // the pid was reused
        Some(_) => Liveness::Alive,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_process_is_alive_and_has_a_token() {
        let me = current();
        assert_eq!(me.pid, std::process::id());
        assert!(parse_token(&me.token).is_some(), "token {:?}", me.token);
        assert_eq!(liveness(&me, &me.host, me.pid, &me.token), Liveness::Alive);
    }

    #[test]
    fn exited_process_reused_pid_and_reboot_are_dead_other_host_unknown() {
        let me = current();
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        let (boot, ns, start) = parse_token(&me.token).unwrap();
        let tok = format!("{boot}/{ns}/{start}");
        assert_eq!(liveness(&me, &me.host, pid, &tok), Liveness::Dead);
        // Our own pid with another start time: a reused pid.
        let reused = format!("{boot}/{ns}/{}", start + 1);
        assert_eq!(liveness(&me, &me.host, me.pid, &reused), Liveness::Dead);
        let rebooted = format!("not-this-boot/{ns}/{start}");
        assert_eq!(liveness(&me, &me.host, me.pid, &rebooted), Liveness::Dead);
        assert_eq!(liveness(&me, "elsewhere", pid, &tok), Liveness::Unknown, "another host cannot be checked");
        let other_ns = format!("{boot}/pid:[1]/{start}");
        assert_eq!(liveness(&me, &me.host, pid, &other_ns), Liveness::Unknown);
        assert_eq!(liveness(&me, &me.host, pid, ""), Liveness::Unknown);
    }

    #[test]
    fn stat_parsing_survives_odd_command_names() {
        let line = "4242 (we (ird) name) S 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 987654 19 20";
        assert_eq!(parse_stat(line), Some(('S', 987654)));
        assert_eq!(parse_stat("4242 (truncated) S 1 2"), None);
        assert!(stat_of(std::process::id()).is_some_and(|(_, start)| start > 0));
    }
}
