//! The multi-process runtime, end to end: `orchestrator up` with real plant
//! and agent processes over iceoryx2.
//!
//! Run with `cargo build --workspace && cargo test --workspace`. Every test
//! is bounded in time, cleans up when it fails (see `common::Orch`), and
//! checks that no process and no shared-memory file of its run remains.

mod common;

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

const RUN_TIMEOUT: Duration = Duration::from_secs(90);

fn tmp() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("safeswarm-test-")
        .tempdir()
        .expect("temp dir")
}

/// Exit status 0, pids distinct and alive-free afterwards, nothing left behind.
fn assert_completed(o: &mut Orch, n_agents: usize) -> Value {
    let st = o.wait(RUN_TIMEOUT);
    assert!(
        st.success(),
        "orchestrator failed ({st}):\n{}",
        o.failure_report()
    );
    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    let (plant, agents) = pids(&s);
    assert_eq!(agents.len(), n_agents, "agent pids {agents:?}");
    let mut all: BTreeSet<u32> = agents.iter().copied().collect();
    all.insert(plant);
    all.insert(o.pid);
    assert_eq!(
        all.len(),
        n_agents + 2,
        "pids not distinct: plant {plant}, agents {agents:?}, orchestrator {}",
        o.pid
    );
    assert!(!all.contains(&0));
    let mut ps = agents.clone();
    ps.push(plant);
    o.assert_clean(&ps);
    s
}

#[test]
fn lockstep_matches_in_process_bit_for_bit() {
    let _g = serial();
    let d = tmp();
    let mut inproc = Orch::up(
        &paper(),
        &d.path().join("inproc"),
        &["--in-process", "--duration", "5"],
    );
    let st = inproc.wait(RUN_TIMEOUT);
    assert!(st.success(), "in-process run failed:\n{}", inproc.output());
    let mut multi = Orch::up(
        &paper(),
        &d.path().join("multi"),
        &["--mode", "lockstep", "--duration", "5"],
    );
    let s = assert_completed(&mut multi, 4);
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["ticks"]["count"], 5000, "{s}");
    let a = inproc.trajectory();
    let b = multi.trajectory();
    assert!(a.len() > 1000, "trajectory too short ({} bytes)", a.len());
    if a != b {
        let first = a
            .iter()
            .zip(&b)
            .position(|(x, y)| x != y)
            .unwrap_or(a.len().min(b.len()));
        let line = a[..first].iter().filter(|&&c| c == b'\n').count() + 1;
        panic!(
            "trajectory.csv differs from --in-process (sizes {} vs {}), first at line {line}",
            a.len(),
            b.len()
        );
    }
    // The round-trip latency is reported.
    let lat = &s["ticks"]["latency_us"];
    for k in ["p50", "p99", "p999"] {
        assert!(
            lat[k].as_f64().is_some_and(|v| v > 0.0),
            "latency {k} missing: {lat}"
        );
    }
    assert!(lat["p50"].as_f64() <= lat["p99"].as_f64());
}

#[test]
fn lockstep_runs_are_deterministic_and_concurrent_runs_isolated() {
    let _g = serial();
    let d = tmp();
    // Two runs started at the same time, in different directories.
    let mut a = Orch::up(
        &paper(),
        &d.path().join("a"),
        &["--mode", "lockstep", "--duration", "3"],
    );
    let mut b = Orch::up(
        &paper(),
        &d.path().join("b"),
        &["--mode", "lockstep", "--duration", "3"],
    );
    let sa = assert_completed(&mut a, 4);
    let sb = assert_completed(&mut b, 4);
    assert_eq!(sa["ticks"]["count"], 3000);
    assert_eq!(sb["ticks"]["count"], 3000);
    let (pa, aa) = pids(&sa);
    let (pb, ab) = pids(&sb);
    assert_ne!(pa, pb);
    assert!(aa.iter().all(|p| !ab.contains(p)));
    let (ca, cb) = (connections_json(&a), connections_json(&b));
    assert_ne!(
        ca["iceoryx2"]["prefix"], cb["iceoryx2"]["prefix"],
        "the two runs shared an iceoryx2 prefix"
    );
    assert!(
        a.trajectory() == b.trajectory(),
        "two lockstep runs wrote different trajectories"
    );
}

/// `connections.json` of a finished run.
fn connections_json(o: &Orch) -> Value {
    let p = o.out.join("connections.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("connections.json is JSON")
}

/// Nodes (process names) that had `service` open, per iceoryx2's listing in connections.json.
fn nodes_of(s: &Value, service_suffix: &str) -> BTreeSet<String> {
    let list = s["iceoryx2_services"]
        .as_array()
        .unwrap_or_else(|| panic!("no iceoryx2_services in connections.json: {s}"));
    let svc = list.iter().find(|e| {
        e["service"]
            .as_str()
            .is_some_and(|n| n.ends_with(service_suffix))
    });
    svc.map(|e| {
        e["nodes"]
            .as_array()
            .expect("nodes")
            .iter()
            .map(|n| n.as_str().expect("name").to_string())
            .collect()
    })
    .unwrap_or_default()
}

fn connection(s: &Value, agent: usize) -> &Value {
    s["connections"]
        .as_array()
        .unwrap_or_else(|| panic!("no connections in connections.json: {s}"))
        .iter()
        .find(|c| c["agent"] == agent)
        .unwrap_or_else(|| panic!("no connection report of agent {agent}"))
}

/// Check both the agents' own reports and iceoryx2's listing against the graph.
fn assert_wiring_matches(s: &Value, sc: &scenario::Scenario) {
    let n = sc.n_followers();
    let mut leader_nodes: BTreeSet<String> = BTreeSet::from(["plant".to_string()]);
    for i in 0..n {
        let c = connection(s, i);
        let linked = sc.graph.has_leader_edge(i);
        assert_eq!(c["leader"], linked, "agent {i} leader subscription: {c}");
        let subscribed: Vec<&str> = c["subscribed"]
            .as_array()
            .expect("subscribed")
            .iter()
            .map(|v| v.as_str().expect("name"))
            .collect();
        assert_eq!(
            subscribed.iter().any(|x| x.ends_with("/leader")),
            linked,
            "agent {i} subscribed {subscribed:?}"
        );
        let nb: Vec<usize> = c["neighbour_estimates"]
            .as_array()
            .expect("neighbour_estimates")
            .iter()
            .map(|v| v.as_u64().expect("id") as usize)
            .collect();
        assert_eq!(
            nb,
            sc.graph.neighbours(i),
            "agent {i} estimate subscriptions"
        );
        let est_subs: BTreeSet<usize> = subscribed
            .iter()
            .filter_map(|x| {
                x.rsplit_once("/estimate/")
                    .and_then(|(_, j)| j.parse().ok())
            })
            .collect();
        assert_eq!(
            est_subs,
            sc.graph.neighbours(i).into_iter().collect::<BTreeSet<_>>()
        );
        if linked {
            leader_nodes.insert(format!("agent-{i}"));
        }
        // iceoryx2's view: estimate/j is open in j and exactly j's neighbours.
        let mut expect: BTreeSet<String> = sc
            .graph
            .neighbours(i)
            .into_iter()
            .map(|j| format!("agent-{j}"))
            .collect();
        expect.insert(format!("agent-{i}"));
        assert_eq!(
            nodes_of(s, &format!("/estimate/{i}")),
            expect,
            "nodes of estimate/{i}"
        );
    }
    assert_eq!(
        nodes_of(s, "/leader"),
        leader_nodes,
        "nodes of the leader service"
    );
}

#[test]
fn the_topology_is_the_wiring() {
    let _g = serial();
    let d = tmp();
    let sc = scenario::load(&paper()).expect("paper scenario");
    let mut o = Orch::up(
        &paper(),
        &d.path().join("paper"),
        &["--mode", "lockstep", "--duration", "0.5"],
    );
    assert_completed(&mut o, 4);
    let s = connections_json(&o);
    assert_wiring_matches(&s, &sc);
    // Followers 3 and 4 (1-based) have no leader edge: they never opened it.
    for i in [2usize, 3] {
        assert!(!sc.graph.has_leader_edge(i));
        assert!(!nodes_of(&s, "/leader").contains(&format!("agent-{i}")));
    }

    // Remove the edge 2–3 (1-based): agents 1 and 2 (0-based) stop reading each other.
    let edited = edited_scenario(
        &paper(),
        d.path(),
        "no-2-3.toml",
        "edges = [[1, 3], [2, 3], [2, 4]]",
        "edges = [[1, 3], [2, 4]]",
    );
    let sc2 = scenario::load(&edited).expect("edited scenario");
    assert_ne!(sc.graph.neighbours(1), sc2.graph.neighbours(1));
    let mut o2 = Orch::up(
        &edited,
        &d.path().join("edited"),
        &["--mode", "lockstep", "--duration", "0.5"],
    );
    assert_completed(&mut o2, 4);
    let s2 = connections_json(&o2);
    assert_wiring_matches(&s2, &sc2);
    assert!(nodes_of(&s, "/estimate/2").contains("agent-1"));
    assert!(!nodes_of(&s2, "/estimate/2").contains("agent-1"));
    assert!(!nodes_of(&s2, "/estimate/1").contains("agent-2"));
}

#[test]
fn ctrl_c_stops_every_process_and_marks_partial_results() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(&paper(), &d.path().join("run"), &["--mode", "lockstep"]);
    o.expect_children(4);
    std::thread::sleep(Duration::from_millis(800));
    let kids = o.note_children();
    o.signal(libc::SIGINT);
    let st = o.wait(Duration::from_secs(20));
    assert_eq!(
        exit_code(&st),
        Some(130),
        "exit status after SIGINT: {st}\n{}",
        o.output()
    );
    let s = o.summary();
    assert_eq!(s["complete"], false, "{s}");
    assert_eq!(s["ending"], "interrupted");
    let done = s["ticks"]["count"].as_u64().expect("ticks.count");
    assert!(done > 0 && done < 300_000, "ticks done {done}");
    let (plant, agents) = pids(&s);
    let mut ps = agents;
    ps.push(plant);
    ps.extend(kids);
    o.assert_clean(&ps);
}

#[test]
fn a_killed_orchestrator_takes_its_children_down_and_the_next_run_cleans_up() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(&paper(), &d.path().join("run"), &["--mode", "lockstep"]);
    o.expect_children(4);
    std::thread::sleep(Duration::from_millis(500));
    let kids = o.note_children();
    assert_eq!(kids.len(), 5, "children {kids:?}");
    let dead_pid = o.pid;
    o.signal(libc::SIGKILL);
    let t = Instant::now();
    let gone = wait_until(Duration::from_secs(5), || kids.iter().all(|&k| !alive(k)));
    let took = t.elapsed();
    assert!(
        gone,
        "children still alive 5 s after the orchestrator was killed"
    );
    assert!(
        took < Duration::from_millis(1500),
        "children took {took:?} to exit after the orchestrator died"
    );
    let _ = o.wait(Duration::from_secs(5));

    // The next run removes what the killed one left.
    let mut next = Orch::up(
        &paper(),
        &d.path().join("next"),
        &["--mode", "lockstep", "--duration", "0.2"],
    );
    assert_completed(&mut next, 4);
    let left = run_files(dead_pid);
    assert!(
        left.is_empty(),
        "files of the killed run survived the next run: {left:?}"
    );
}

/// An agent killed from outside is a fault, not a failure: the run goes on
/// with the failsafe flying that UAV and ends with exit status 0. (150 s of
/// simulated time, ~3 s of wall time here: the kill comes once tick 0 has
/// started, which can be up to a second after it, and a 60 s run took
/// ~1.3 s.)
#[test]
fn a_crashed_agent_is_a_fault_not_a_run_failure() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("run"),
        &["--mode", "lockstep", "--duration", "150"],
    );
    o.expect_children(4);
    // Tick 0 has started once connections.json exists (a fixed sleep raced
    // the end of a fast lockstep run).
    let wiring = d.path().join("run/connections.json");
    assert!(
        wait_until(Duration::from_secs(20), || wiring.exists()),
        "tick 0 never started:\n{}",
        o.output()
    );
    let kids = o.note_children();
    let victim = *kids
        .iter()
        .find(|&&k| comm(k) == "agent")
        .expect("an agent process");
    // SAFETY: an agent process of this test's run.
    unsafe {
        libc::kill(victim as libc::pid_t, libc::SIGKILL);
    }
    let st = o.wait(Duration::from_secs(60));
    assert!(
        st.success(),
        "exit status after an agent crash: {st}\n{}",
        o.output()
    );
    let s = o.summary();
    assert_eq!(s["ending"], "completed", "{s}");
    assert_eq!(s["ticks"]["count"], 150_000);
    let (plant, agents) = pids(&s);
    let idx = agents
        .iter()
        .position(|&p| p == victim)
        .expect("victim among the agents");
    let dead = s["dead_agents"].as_array().expect("dead_agents");
    assert!(
        dead.iter().any(|x| x["agent"] == idx),
        "dead_agents {dead:?} lacks agent {idx}"
    );
    let exits = s["agent_exits"].as_array().expect("agent_exits");
    assert!(
        exits.iter().any(
            |x| x["pid"] == victim && x["exit"].as_str().is_some_and(|e| e.contains("SIGKILL"))
        ),
        "agent_exits {exits:?}"
    );
    let mut ps = agents;
    ps.push(plant);
    ps.extend(kids);
    o.assert_clean(&ps);
}

#[test]
fn thirty_two_followers_run_in_lockstep() {
    let _g = serial();
    let d = tmp();
    let sc = common::repo().join("scenarios/swarm32.toml");
    let mut o = Orch::up(
        &sc,
        &d.path().join("swarm32"),
        &["--mode", "lockstep", "--duration", "0.3"],
    );
    let s = assert_completed(&mut o, 32);
    assert_eq!(s["agents"], 32);
    assert_eq!(s["ticks"]["count"], 300);
}

#[test]
fn realtime_runs_on_the_wall_clock_and_counts_deadlines() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("rt"),
        &["--mode", "realtime", "--duration", "2"],
    );
    let t = Instant::now();
    let s = assert_completed(&mut o, 4);
    let wall = t.elapsed();
    assert_eq!(s["mode"], "realtime");
    assert_eq!(s["ticks"]["count"], 2000);
    // 2000 ticks of 1 ms on the wall clock cannot take less than 2 s.
    assert!(
        wall >= Duration::from_secs(2),
        "realtime run took only {wall:?}"
    );
    let missed = s["ticks"]["missed"].as_u64().expect("ticks.missed");
    assert!(missed <= 2000, "missed {missed}");
    assert!(
        s["realtime"]["missed_per_agent"]
            .as_array()
            .is_some_and(|a| a.len() == 4),
        "{s}"
    );
    assert!(
        s["link_staleness"].as_array().is_some_and(|l| l.len() == 6),
        "per-link staleness: {}",
        s["link_staleness"]
    );
}

/// The acceptance figure: 30 s at 1 kHz with 4 agents, ≤ 0.1 % missed ticks.
/// Long and load-sensitive, so opt-in: `cargo test -p safeswarm-tests -- --ignored realtime_30s`.
#[test]
#[ignore]
fn realtime_30s_at_1khz_misses_at_most_0_1_percent() {
    let _g = serial();
    let d = tmp();
    let mut o = Orch::up(
        &paper(),
        &d.path().join("rt30"),
        &["--mode", "realtime", "--duration", "30"],
    );
    let s = assert_completed(&mut o, 4);
    let missed = s["ticks"]["missed"].as_u64().expect("ticks.missed");
    eprintln!("missed {missed} of 30000; usage {}", s["process_usage"]);
    assert!(missed <= 30, "missed {missed} of 30000 ticks (> 0.1 %)");
}

// The wall-time figure (lockstep within 2x of --in-process) is measured by
// `orchestrator bench --scenario scenarios/paper.toml`, not by a timed test.
