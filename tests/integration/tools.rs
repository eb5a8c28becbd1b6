//! The machine-facing small tools: shell completions that a shell really loads, and
//! `dualcam doctor` on this machine.

use std::process::{Command, Stdio};

use crate::util::{bin, dualcam_in};

#[test]
fn completions_load_in_bash_and_name_every_command() {
    let (ok, bash, err) = dualcam_in(&["completions", "bash"]);
    assert!(ok, "{err}");
    for cmd in ["up", "swap", "chaos", "doctor", "completions", "bench"] {
        assert!(bash.contains(cmd), "bash completions without {cmd}");
    }
    // bash itself takes them: `complete -p dualcam` names the completion function
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "source <({} completions bash) && complete -p dualcam",
            bin("dualcam").display()
        ))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && said.contains("dualcam"),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for shell in ["zsh", "fish"] {
        let (ok, text, err) = dualcam_in(&["completions", shell]);
        assert!(ok && text.contains("doctor"), "{shell}: {err}");
    }
    let (ok, _, err) = dualcam_in(&["completions", "tcsh"]);
    assert!(
        !ok && err.contains("bash"),
        "an unknown shell names the known ones: {err}"
    );
}

#[test]
fn doctor_judges_this_machine_one_line_per_check() {
    let out = Command::new(bin("dualcam"))
        .args(["doctor", "--json"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let checks: Vec<&str> = lines.iter().map(|l| l["check"].as_str().unwrap()).collect();
    assert_eq!(
        checks,
        [
            "sched-fifo",
            "memlock",
            "cpu-dma-latency",
            "cameras",
            "serial",
            "sitl",
            "shm",
            "clocksource"
        ]
    );
    let failed: Vec<&serde_json::Value> = lines.iter().filter(|l| l["level"] == "fail").collect();
    for l in &lines {
        assert!(
            ["pass", "warn", "fail"].contains(&l["level"].as_str().unwrap()),
            "{l}"
        );
        // a warning of something absent may have nothing to run; a failure always has
        if l["level"] == "fail" {
            assert!(l["fix"].is_string(), "a failure without its fix: {l}");
        }
    }
    assert_eq!(
        out.status.success(),
        failed.is_empty(),
        "exit status against the failures: {text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // what this machine is known to allow: root is granted SCHED_FIFO (the test command
    // runs as root here), and /dev/shm is mounted
    // SAFETY: geteuid takes nothing.
    if unsafe { libc::geteuid() } == 0 {
        assert_eq!(
            lines[0]["level"], "pass",
            "root refused SCHED_FIFO: {}",
            lines[0]
        );
    }
    assert!(
        lines[6]["found"].as_str().unwrap().contains("/dev/shm"),
        "{}",
        lines[6]
    );
}
