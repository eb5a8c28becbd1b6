//! `deploy/two-host/netns.sh`: two network namespaces joined by a veth pair, the two "hosts"
//! the two-host set runs on (issue 20). A TCP connection from the vehicle to the ground works,
//! nothing but the pair's subnet is routed, a cut stops it and a restore brings it back,
//! and `down` leaves nothing. Needs root; skips with a message where namespaces can't be made.

use std::process::{Command, Output};

use crate::util::{python, repo};

fn netns(args: &[&str]) -> Output {
    Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(args)
        .output()
        .expect("running deploy/two-host/netns.sh")
}

/// Removes the pair whatever the test's end.
struct Pair(String);

impl Drop for Pair {
    fn drop(&mut self) {
        let _ = netns(&["down", "--prefix", &self.0]);
    }
}

/// Connects from the vehicle to a listener on the ground, once: true when a byte came back.
fn connects(prefix: &str) -> bool {
    let py = python();
    let py = py.to_str().unwrap();
    let server = Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(["exec", "ground", "--prefix", prefix, "--", py, "-c"])
        .arg(
            "import socket\n\
             s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)\n\
             s.bind(('10.213.0.1', 7447)); s.listen(1); s.settimeout(5)\n\
             try:\n    c, _ = s.accept(); c.sendall(b'k'); c.close()\n\
             except OSError:\n    pass\n",
        )
        .spawn()
        .unwrap();
    let client = Command::new(repo().join("deploy/two-host/netns.sh"))
        .args(["exec", "vehicle", "--prefix", prefix, "--", py, "-c"])
        .arg(
            "import socket, sys, time\n\
             for _ in range(10):\n\
             \x20   try:\n\
             \x20       c = socket.create_connection(('10.213.0.1', 7447), timeout=0.5)\n\
             \x20       sys.exit(0 if c.recv(1) == b'k' else 1)\n\
             \x20   except OSError:\n\
             \x20       time.sleep(0.1)\n\
             sys.exit(1)\n",
        )
        .output()
        .unwrap();
    let mut server = server;
    let _ = server.kill();
    let _ = server.wait();
    client.status.success()
}

#[test]
fn two_namespaces_join_cut_restore_and_go() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: network namespaces need root");
        return;
    }
    let prefix = format!("t{}", std::process::id() % 100_000);
    let up = netns(&["up", "--prefix", &prefix]);
    if up.status.code() == Some(1) {
        eprintln!("skipped: {}", String::from_utf8_lossy(&up.stderr).trim());
        return;
    }
    let pair = Pair(prefix.clone());
    assert!(
        up.status.success(),
        "{}",
        String::from_utf8_lossy(&up.stderr)
    );
    // a second up checks and keeps the pair
    let again = netns(&["up", "--prefix", &prefix]);
    assert!(String::from_utf8_lossy(&again.stdout).contains("exist"));

    // only the pair's subnet is routed from the vehicle
    let routes = netns(&["exec", "vehicle", "--prefix", &prefix, "--", "ip", "route"]);
    let routes = String::from_utf8_lossy(&routes.stdout);
    assert_eq!(routes.lines().count(), 1, "{routes}");
    assert!(routes.starts_with("10.213.0.0/24"), "{routes}");

    assert!(connects(&prefix), "the vehicle reaches the ground");
    assert!(netns(&["cut", "--prefix", &prefix]).status.success());
    assert!(!connects(&prefix), "a cut link carries nothing");
    assert!(netns(&["restore", "--prefix", &prefix]).status.success());
    assert!(connects(&prefix), "the restored link carries again");

    // a bad prefix is refused by name
    let bad = netns(&["up", "--prefix", "Bad_Name"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("Bad_Name"));

    drop(pair);
    let status =
        String::from_utf8_lossy(&netns(&["status", "--prefix", &prefix]).stdout).to_string();
    assert_eq!(status.matches("absent").count(), 2, "{status}");
}
