//! A run over two "hosts" on one machine: `orchestrator up --deploy` (the
//! plant's host `base`, followers 1 and 2) and an `orchestrator join`
//! daemon (host `lab2`, followers 3 and 4), each with its own iceoryx2
//! root, bridged by Zenoh over 127.0.0.1 only (no multicast scouting, no
//! gossip).

mod common;

use std::time::Duration;

use common::*;

const DEPLOY: &str = "plant = \"base\"\n\n[hosts.base]\n[hosts.lab2]\nfollowers = [3, 4]\n";

/// `orchestrator up` of the paper in `mode` for `duration` s under `dir`,
/// deployed over the hosts of [`DEPLOY`] and listening on a free loopback
/// port; the run and that endpoint.
fn up_split(dir: &std::path::Path, mode: &str, duration: &str) -> (Orch, String) {
    let deploy = dir.join("deploy.toml");
    std::fs::write(&deploy, DEPLOY).expect("deployment file");
    let deploy_arg = deploy.to_string_lossy().to_string();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let o = Orch::up(
        &paper(),
        &dir.join(format!("split-{mode}")),
        &[
            "--mode",
            mode,
            "--duration",
            duration,
            "--deploy",
            &deploy_arg,
            "--listen",
            &endpoint,
        ],
    );
    (o, endpoint)
}

#[test]
fn paper_split_over_two_hosts_equals_in_process_and_a_wrong_host_is_refused() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let duration = "0.5";

    let mut reference = Orch::up(
        &paper(),
        &dir.path().join("inproc"),
        &["--in-process", "--duration", duration],
    );
    let st = reference.wait(Duration::from_secs(120));
    assert!(st.success(), "{}", reference.output());

    let (mut o, endpoint) = up_split(dir.path(), "lockstep", duration);
    // A host with another scenario, and one the deployment does not name,
    // are refused with the reason.
    let mut other = Join::start(
        &paper(),
        &endpoint,
        "lab2",
        &dir.path().join("other"),
        &["--duration", "0.6"],
    );
    let st = other.wait(Duration::from_secs(60));
    assert_eq!(st.code(), Some(1), "{}", other.output());
    assert!(
        other.output().contains("holds a different scenario"),
        "{}",
        other.output()
    );
    let mut stranger = Join::start(
        &paper(),
        &endpoint,
        "lab9",
        &dir.path().join("stranger"),
        &["--duration", duration],
    );
    let st = stranger.wait(Duration::from_secs(60));
    assert_eq!(st.code(), Some(1), "{}", stranger.output());
    assert!(
        stranger
            .output()
            .contains("not in the run's deployment (hosts: base, lab2)"),
        "{}",
        stranger.output()
    );

    let mut join = Join::start(
        &paper(),
        &endpoint,
        "lab2",
        &dir.path().join("lab2"),
        &["--duration", duration],
    );
    assert!(
        join.wait_for_agents(2, Duration::from_secs(60)),
        "the join did not start followers 3 and 4:\n{}",
        join.output()
    );
    let st = o.wait(Duration::from_secs(240));
    assert!(st.success(), "{}\njoin:\n{}", o.output(), join.output());
    let js = join.wait(Duration::from_secs(30));
    assert!(js.success(), "{}", join.output());

    let (a, b) = (reference.trajectory(), o.trajectory());
    assert!(a.len() > 1000, "trajectory too short: {} bytes", a.len());
    assert!(
        a == b,
        "trajectory.csv split over two hosts differs from --in-process"
    );

    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    // Every receiver accepted the bridges' publishers for the followers of
    // the other host (and dropped nothing): no intrusion on either host.
    let faults = s["faults"].as_array().expect("faults");
    assert!(
        faults.iter().all(|f| f["kind"] != "intrusion"),
        "{faults:?}"
    );
    let (plant, agents) = pids(&s);
    assert_eq!(agents.len(), 4);
    assert!(agents[0] > 0 && agents[1] > 0, "{agents:?}");
    assert_eq!(&agents[2..], [0, 0], "followers 3, 4 run on the other host");

    let text = std::fs::read_to_string(o.out.join("connections.json")).expect("connections.json");
    let c: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    assert_eq!(c["zenoh"]["follower_hosts"]["3"], "lab2", "{c}");
    assert_eq!(c["zenoh"]["follower_hosts"]["1"], "base", "{c}");
    let links = c["zenoh"]["estimate_links"].as_array().expect("links");
    assert!(!links.is_empty(), "{c}");
    for l in links {
        let (f, t) = (l["from"].as_u64(), l["to"].as_u64());
        assert_ne!(
            f.map(|x| x >= 3),
            t.map(|x| x >= 3),
            "a link within one host went over Zenoh: {l}"
        );
    }
    // The plant's host accepted followers 3 and 4's estimates and commands
    // from its bridge, not from the publishers the agents reported on
    // their own host.
    for (f, i) in [("3", 2), ("4", 3)] {
        let stand_in = &c["zenoh"]["stand_ins"][f];
        let own = &c["connections"][i]["ports"];
        for port in ["estimate", "command"] {
            let id = stand_in[port].as_str().expect("an id");
            assert_ne!(id, "0".repeat(32), "{c}");
            assert_ne!(stand_in[port], own[port], "{c}");
        }
    }
    assert!(c["zenoh"]["stand_ins"]["1"].is_null(), "{c}");
    // The remote agents' own reports came back through the bridge.
    let reported: Vec<u64> = c["connections"]
        .as_array()
        .expect("connections")
        .iter()
        .filter_map(|x| x["agent"].as_u64())
        .collect();
    assert_eq!(reported, [0, 1, 2, 3], "{c}");

    let mut run_pids = agents[..2].to_vec();
    run_pids.push(plant);
    o.assert_clean(&run_pids);
    let remote = join.agents();
    assert!(
        wait_until(Duration::from_secs(3), || remote.iter().all(|&p| !alive(p))),
        "agents of the other host still alive"
    );
    assert!(
        run_files(join.pid).is_empty(),
        "the other host's iceoryx2 files were left: {:?}",
        run_files(join.pid)
    );
}

/// Realtime over two hosts: the joining host's agents wait on that host's
/// own tick bell (rung by its bridge). Killing the joining host's daemon
/// mid-run makes followers 3 and 4 dead (live `kill` faults, the plant's
/// safety kept for the others), the run completes with exit 0, and no
/// process of either host is left.
#[test]
fn realtime_split_and_a_vanished_host_is_its_agents_deaths() {
    vanished_host("realtime", "4");
}

/// The same in lockstep: the plant, waiting inside the tick for the
/// vanished host's commands, takes the host's loss at once (not its 1 s
/// timeout, and without signalling the bridge that stands for them).
#[test]
fn lockstep_split_and_a_vanished_host_is_its_agents_deaths() {
    // 20 s of simulated time: still flying when the host goes (~0.3 s of
    // wall time per simulated second here).
    vanished_host("lockstep", "20");
}

/// Run the paper split over two hosts in `mode` for `duration` s, kill the joining host's
/// daemon mid-run, check that its followers die of the host's loss, that the
/// run goes on to its end and that it cleans up.
fn vanished_host(mode: &str, duration: &str) {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut o, endpoint) = up_split(dir.path(), mode, duration);
    let mut join = Join::start(
        &paper(),
        &endpoint,
        "lab2",
        &dir.path().join("lab2"),
        &["--duration", duration],
    );
    assert!(
        join.wait_for_agents(2, Duration::from_secs(30)),
        "the join did not start followers 3 and 4:\n{}",
        join.output()
    );
    // Tick 0 has started (the first connections.json is written then)
    // with every follower connected; let the remote agents fly a while.
    let wiring = o.out.join("connections.json");
    assert!(
        wait_until(Duration::from_secs(20), || wiring.exists()),
        "the run did not start:\n{}\njoin:\n{}",
        o.output(),
        join.output()
    );
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: the join daemon this test started.
    unsafe {
        libc::kill(join.pid as libc::pid_t, libc::SIGKILL);
    }
    let st = o.wait(Duration::from_secs(60));
    assert!(st.success(), "{}\njoin:\n{}", o.output(), join.output());

    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    let dead: Vec<u64> = s["dead_agents"]
        .as_array()
        .expect("dead_agents")
        .iter()
        .filter_map(|d| d["agent"].as_u64())
        .collect();
    assert_eq!(dead, [2, 3], "followers 3 and 4 dead, no other: {s}");
    for d in s["dead_agents"].as_array().expect("dead_agents") {
        assert!(
            d["reason"] == "host `lab2` left the run",
            "the host's loss, not a timeout: {d}"
        );
    }
    let kills: Vec<&serde_json::Value> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter(|f| f["kind"] == "kill")
        .collect();
    assert_eq!(kills.len(), 2, "{kills:?}");
    for f in &kills {
        assert_eq!(f["source"], "live", "{f}");
        assert!(f["min_h_live"].as_f64().is_some_and(|h| h > 0.0), "{f}");
    }

    let (plant, agents) = pids(&s);
    let mut run_pids = agents[..2].to_vec();
    run_pids.push(plant);
    o.assert_clean(&run_pids);
    let remote = join.agents();
    assert!(
        wait_until(Duration::from_secs(5), || remote.iter().all(|&p| !alive(p))),
        "agents of the vanished host still alive"
    );
}
