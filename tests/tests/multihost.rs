//! A run over two "hosts" on one machine: `orchestrator up --deploy` (the
//! plant's host `base`, followers 1 and 2) and an `orchestrator join`
//! daemon (host `lab2`, followers 3 and 4), each with its own iceoryx2
//! root, bridged by Zenoh over 127.0.0.1 only (no multicast scouting, no
//! gossip).

mod common;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;

const DEPLOY: &str = "plant = \"base\"\n\n[hosts.base]\n[hosts.lab2]\nfollowers = [3, 4]\n";

/// `orchestrator up` of the paper in `mode` for `duration` s under `dir`,
/// deployed over the hosts of [`DEPLOY`] and listening on a free loopback
/// port; the run and that endpoint.
fn up_split(dir: &Path, mode: &str, duration: &str) -> (Orch, String) {
    up_deployed(dir, &paper(), DEPLOY, mode, duration)
}

/// `orchestrator join` of `scenario` as host `lab2` (its output under
/// `dir/lab2`) on `endpoint`, for `duration` s.
fn join_lab2(dir: &Path, scenario: &Path, endpoint: &str, duration: &str) -> Join {
    Join::start(
        scenario,
        endpoint,
        "lab2",
        &dir.join("lab2"),
        &["--duration", duration],
    )
}

/// `orchestrator up` of `scenario` deployed as `deploy` (the file's text).
fn up_deployed(
    dir: &Path,
    scenario: &Path,
    deploy: &str,
    mode: &str,
    duration: &str,
) -> (Orch, String) {
    let file = dir.join("deploy.toml");
    std::fs::write(&file, deploy).expect("deployment file");
    let deploy_arg = file.to_string_lossy().to_string();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let o = Orch::up(
        scenario,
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

    let mut join = join_lab2(dir.path(), &paper(), &endpoint, duration);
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
    // Followers 1 and 3 hear only followers of the other host: their link
    // ages were restamped on arrival (age at send-out + half the bridges'
    // round trip), so they are a tick's wall time or so (an age that
    // reached an agent unrestamped would read as ~the machine's uptime).
    // Followers 3 and 4's worlds crossed the same way: their delay is the
    // flight and the bridges' turns, not the uptime.
    for (figure, followers) in [("agent_link_us", [0, 2]), ("agent_world_delay_us", [2, 3])] {
        for i in followers {
            let p50 = s[figure][i]["p50"].as_f64();
            assert!(
                p50.is_some_and(|us| us > 0.0 && us < 1e6),
                "follower {}: {figure} p50 {p50:?}: {}",
                i + 1,
                s[figure]
            );
        }
    }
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

    both_hosts_clean(&mut o, &join, plant, &agents, true);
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
    let mut join = join_lab2(dir.path(), &paper(), &endpoint, duration);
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
    // The killed daemon could not remove its iceoryx2 files (its drop in
    // this test sweeps them).
    both_hosts_clean(&mut o, &join, plant, &agents, false);
}

/// Nothing of either host is left: the plant host's run (its plant,
/// followers 1 and 2 of `agents`, every process `o` saw, its files) and the
/// joined host's agents, and with `remote_files` its iceoryx2 files.
fn both_hosts_clean(o: &mut Orch, join: &Join, plant: u32, agents: &[u32], remote_files: bool) {
    let mut run_pids = agents[..2].to_vec();
    run_pids.push(plant);
    o.assert_clean(&run_pids);
    let remote = join.agents();
    assert!(
        wait_until(Duration::from_secs(5), || remote.iter().all(|&p| !alive(p))),
        "agents of the other host still alive"
    );
    if remote_files {
        assert!(
            run_files(join.pid).is_empty(),
            "the other host's iceoryx2 files were left: {:?}",
            run_files(join.pid)
        );
    }
}

/// paper.toml with `faults` (TOML `[[faults]]` tables) appended, in `dir`.
fn paper_with(dir: &Path, name: &str, faults: &str) -> PathBuf {
    let text = std::fs::read_to_string(paper()).expect("paper.toml");
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, format!("{text}\n{faults}\n")).expect("write scenario");
    p
}

/// What a watcher saw of one process.
#[derive(Debug, Default, Clone, Copy)]
struct Seen {
    stopped: bool,
    gone_at: Option<Instant>,
}

/// Looks at the states (`/proc/<pid>/stat`) of the children of a
/// process every 200 µs until dropped. It finds the children itself, from
/// the moment it is made until `agents` of them run `agent`: made right
/// after `orchestrator join` is started, it watches the join's agents from
/// their fork, before the run can begin (a lockstep stall of a few hundred ticks is
/// over in milliseconds, sooner than a test can list the agents and start
/// looking).
struct Watcher {
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<Vec<(u32, Seen)>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Watcher {
    fn children_of(parent: u32, agents: usize) -> Watcher {
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(Mutex::new(Vec::<(u32, Seen)>::new()));
        let (st, sn) = (Arc::clone(&stop), Arc::clone(&seen));
        let thread = std::thread::spawn(move || {
            let mut found = false;
            while !st.load(Ordering::Relaxed) {
                let mut seen = sn.lock().expect("watcher");
                if !found {
                    for k in children_of(parent) {
                        if !seen.iter().any(|(p, _)| *p == k) {
                            seen.push((k, Seen::default()));
                        }
                    }
                    found = seen.iter().filter(|(p, _)| comm(*p) == "agent").count() >= agents;
                }
                for (pid, s) in seen.iter_mut() {
                    let state = std::fs::read_to_string(format!("/proc/{pid}/stat"))
                        .ok()
                        .and_then(|t| t.rfind(')').and_then(|i| t[i + 1..].trim().chars().next()));
                    match state {
                        Some('T' | 't') => s.stopped = true,
                        None | Some('Z' | 'X') if s.gone_at.is_none() => {
                            s.gone_at = Some(Instant::now())
                        }
                        _ => {}
                    }
                }
                drop(seen);
                std::thread::sleep(Duration::from_micros(200));
            }
        });
        Watcher {
            stop,
            seen,
            thread: Some(thread),
        }
    }

    fn of(&self, pid: u32) -> Seen {
        let seen = self.seen.lock().expect("watcher");
        seen.iter()
            .find(|(p, _)| *p == pid)
            .map(|(_, s)| *s)
            .unwrap_or_else(|| panic!("pid {pid} not watched"))
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The in-process reference of `scenario` for `duration` s; its trajectory.
fn in_process(dir: &Path, scenario: &Path, duration: &str) -> Vec<u8> {
    let mut r = Orch::up(
        scenario,
        &dir.join("inproc"),
        &["--in-process", "--duration", duration],
    );
    let st = r.wait(Duration::from_secs(120));
    assert!(st.success(), "{}", r.output());
    let t = r.trajectory();
    assert!(t.len() > 1000, "trajectory too short: {} bytes", t.len());
    t
}

/// The pid of follower `f` (1-based) as its agent reported it
/// (`connections.json`).
fn agent_pid(o: &Orch, f: usize) -> u32 {
    let text = std::fs::read_to_string(o.out.join("connections.json")).expect("connections.json");
    let c: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    c["connections"]
        .as_array()
        .and_then(|a| a.iter().find(|x| x["agent"] == f - 1))
        .and_then(|x| x["pid"].as_u64())
        .unwrap_or_else(|| panic!("no pid of follower {f} in {c}")) as u32
}

/// Faults on another host's processes, scripted, lockstep: follower 3
/// (on `lab2`) is stalled (SIGSTOP by its host's daemon, the plant waiting
/// until it is stopped), resumed (SIGCONT after the world of the stall's
/// end) and later killed (the plant publishes no further world until
/// `lab2` confirms the process is gone). `trajectory.csv` is the bytes of
/// `--in-process`, and the process on the other host really was stopped,
/// then gone while follower 4 still ran.
#[test]
fn scripted_stall_and_kill_of_a_remote_follower_equal_in_process() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let duration = "1.2";
    let sc = paper_with(
        dir.path(),
        "remote-faults",
        "[[faults]]\nkind = \"stall\"\nagent = 3\nat = 0.2\nduration = 0.5\n\n\
         [[faults]]\nkind = \"kill\"\nagent = 3\nat = 0.8\n",
    );
    let reference = in_process(dir.path(), &sc, duration);

    let (mut o, endpoint) = up_deployed(dir.path(), &sc, DEPLOY, "lockstep", duration);
    let mut join = join_lab2(dir.path(), &sc, &endpoint, duration);
    let watch = Watcher::children_of(join.pid, 2);
    assert!(
        join.wait_for_agents(2, Duration::from_secs(60)),
        "the join did not start followers 3 and 4:\n{}",
        join.output()
    );
    let st = o.wait(Duration::from_secs(120));
    assert!(st.success(), "{}\njoin:\n{}", o.output(), join.output());
    let js = join.wait(Duration::from_secs(30));
    assert!(js.success(), "{}", join.output());
    let (p3, p4) = (agent_pid(&o, 3), agent_pid(&o, 4));
    let (s3, s4) = (watch.of(p3), watch.of(p4));
    drop(watch);

    let b = o.trajectory();
    assert!(
        reference == b,
        "trajectory.csv with faults on the other host differs from --in-process"
    );
    assert!(s3.stopped, "follower 3's process was never seen stopped");
    assert!(!s4.stopped, "follower 4's process was stopped");
    let (g3, g4) = (
        s3.gone_at.expect("follower 3 gone"),
        s4.gone_at.expect("4 gone"),
    );
    assert!(g3 < g4, "follower 3's process was gone only at the end");
    let out = join.output();
    assert!(
        out.contains("follower 3: agent killed by signal 9 (SIGKILL)"),
        "{out}"
    );
    assert!(
        out.contains("follower 4: agent exited with status 0"),
        "{out}"
    );
    let s = o.summary();
    let dead: Vec<(u64, &str)> = s["dead_agents"]
        .as_array()
        .expect("dead_agents")
        .iter()
        .map(|d| {
            (
                d["agent"].as_u64().unwrap_or(99),
                d["reason"].as_str().unwrap_or(""),
            )
        })
        .collect();
    assert_eq!(dead, [(2, "killed (fault)")], "{s}");
    let (plant, agents) = pids(&s);
    both_hosts_clean(&mut o, &join, plant, &agents, true);
}

/// Scripted link faults on graph edges whose ends are on different hosts
/// (the paper split as [`DEPLOY`]: every edge crosses): a delay of 1 → 3,
/// a drop on 2 → 4 and 4 → 2, a partition of 3 → 2. They act in the
/// receiving agents' inboxes, on either host: lockstep gives the bytes of
/// `--in-process`.
#[test]
fn link_faults_on_bridged_links_equal_in_process() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let duration = "1";
    let sc = paper_with(
        dir.path(),
        "remote-links",
        "[[faults]]\nkind = \"delay\"\nlink = [1, 3]\nat = 0.2\nduration = 0.5\ndelay = 0.05\n\n\
         [[faults]]\nkind = \"drop\"\nlinks = [[2, 4], [4, 2]]\nat = 0.1\nduration = 0.6\nprobability = 0.5\nseed = 7\n\n\
         [[faults]]\nkind = \"partition\"\nlink = [3, 2]\nat = 0.3\nduration = 0.4\n",
    );
    let reference = in_process(dir.path(), &sc, duration);
    let (mut o, endpoint) = up_deployed(dir.path(), &sc, DEPLOY, "lockstep", duration);
    let mut join = join_lab2(dir.path(), &sc, &endpoint, duration);
    let st = o.wait(Duration::from_secs(120));
    assert!(st.success(), "{}\njoin:\n{}", o.output(), join.output());
    assert!(
        join.wait(Duration::from_secs(30)).success(),
        "{}",
        join.output()
    );
    assert!(
        reference == o.trajectory(),
        "trajectory.csv with link faults on bridged links differs from --in-process"
    );
    let s = o.summary();
    let mut kinds: Vec<&str> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter_map(|f| f["kind"].as_str())
        .collect();
    kinds.sort_unstable();
    assert_eq!(kinds, ["delay", "drop", "partition"], "{s}");
    // Each acted in its receiver's inbox, on both hosts.
    let inbox = s["inbox"].as_array().expect("inbox");
    let n = |i: usize, k: &str| inbox[i][k].as_u64().unwrap_or(0);
    assert!(n(2, "delayed_by_fault") > 0, "1 → 3 (into lab2): {inbox:?}");
    assert!(n(3, "dropped_by_fault") > 0, "2 → 4 (into lab2): {inbox:?}");
    assert!(
        n(1, "dropped_by_fault") > 0,
        "4 → 2, 3 → 2 (into base): {inbox:?}"
    );
}

/// Three "hosts": the plant's with follower 1, `lab2` with follower 2 and
/// `lab3` with followers 3 and 4, so that the estimates of 2 ↔ 3 and 2 ↔ 4
/// go from one joined host to the other through the plant host's router,
/// one of them delayed. Lockstep gives the bytes of `--in-process`.
#[test]
fn three_hosts_equal_in_process() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let duration = "0.6";
    let sc = paper_with(
        dir.path(),
        "three-hosts",
        "[[faults]]\nkind = \"delay\"\nlink = [2, 3]\nat = 0.1\nduration = 0.3\ndelay = 0.02\n",
    );
    let reference = in_process(dir.path(), &sc, duration);
    let deploy = "plant = \"base\"\n\n[hosts.base]\n[hosts.lab2]\nfollowers = [2]\n\
                  [hosts.lab3]\nfollowers = [3, 4]\n";
    let (mut o, endpoint) = up_deployed(dir.path(), &sc, deploy, "lockstep", duration);
    let mut joins: Vec<Join> = ["lab2", "lab3"]
        .iter()
        .map(|h| {
            Join::start(
                &sc,
                &endpoint,
                h,
                &dir.path().join(h),
                &["--duration", duration],
            )
        })
        .collect();
    let st = o.wait(Duration::from_secs(120));
    let outputs = |js: &[Join]| js.iter().map(|j| j.output()).collect::<Vec<_>>().join("\n");
    assert!(st.success(), "{}\njoins:\n{}", o.output(), outputs(&joins));
    for j in &mut joins {
        assert!(j.wait(Duration::from_secs(30)).success(), "{}", j.output());
    }
    assert!(
        reference == o.trajectory(),
        "trajectory.csv over three hosts differs from --in-process"
    );
    let text = std::fs::read_to_string(o.out.join("connections.json")).expect("connections.json");
    let c: serde_json::Value = serde_json::from_str(&text).expect("JSON");
    let hosts = &c["zenoh"]["follower_hosts"];
    assert_eq!(
        [&hosts["1"], &hosts["2"], &hosts["3"], &hosts["4"]],
        ["base", "lab2", "lab3", "lab3"],
        "{c}"
    );
    let (plant, agents) = pids(&o.summary());
    o.assert_clean(&[agents[0], plant]);
    for j in &joins {
        assert!(run_files(j.pid).is_empty(), "{:?}", run_files(j.pid));
    }
}

/// `orchestrator RUN ARGS...` (a live request); its output.
fn live(run: &Path, cmd: &str, args: &[&str]) -> std::process::Output {
    std::process::Command::new(orchestrator_bin())
        .arg(cmd)
        .arg(run)
        .args(args)
        .output()
        .expect("live request")
}

/// Live faults on another host's processes (realtime): `orchestrator
/// stall RUN 3` stops follower 3's process on `lab2`, `orchestrator kill
/// RUN 4` kills follower 4's there (through the plant, its bridge and
/// `lab2`'s daemon); both are reported as for a local follower and the
/// run ends with exit 0.
#[test]
fn live_stall_and_kill_of_remote_followers() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut o, endpoint) = up_split(dir.path(), "realtime", "3");
    let mut join = join_lab2(dir.path(), &paper(), &endpoint, "3");
    let watch = Watcher::children_of(join.pid, 2);
    assert!(
        join.wait_for_agents(2, Duration::from_secs(30)),
        "{}",
        join.output()
    );
    let wiring = o.out.join("connections.json");
    assert!(
        wait_until(Duration::from_secs(20), || wiring.exists()),
        "the run did not start:\n{}\njoin:\n{}",
        o.output(),
        join.output()
    );
    let run = o.out.clone();
    let stall = live(&run, "stall", &["3", "400ms"]);
    assert!(stall.status.success(), "stall refused: {stall:?}");
    let kill = live(&run, "kill", &["4"]);
    assert!(kill.status.success(), "kill refused: {kill:?}");
    let st = o.wait(Duration::from_secs(60));
    assert!(st.success(), "{}\njoin:\n{}", o.output(), join.output());
    assert!(
        join.wait(Duration::from_secs(30)).success(),
        "{}",
        join.output()
    );
    let (p3, p4) = (agent_pid(&o, 3), agent_pid(&o, 4));
    let (s3, s4) = (watch.of(p3), watch.of(p4));
    drop(watch);
    assert!(s3.stopped, "follower 3's process was never seen stopped");
    let (g3, g4) = (s3.gone_at.expect("3 gone"), s4.gone_at.expect("4 gone"));
    assert!(g4 < g3, "follower 4's process was gone only at the end");
    let out = join.output();
    assert!(
        out.contains("follower 4: agent killed by signal 9 (SIGKILL)"),
        "{out}"
    );
    assert!(
        out.contains("follower 3: agent exited with status 0"),
        "{out}"
    );
    let s = o.summary();
    let dead: Vec<u64> = s["dead_agents"]
        .as_array()
        .expect("dead_agents")
        .iter()
        .filter_map(|d| d["agent"].as_u64())
        .collect();
    assert_eq!(dead, [3], "{s}");
    let live_kinds: Vec<&str> = s["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter(|f| f["source"] == "live")
        .filter_map(|f| f["kind"].as_str())
        .collect();
    assert_eq!(live_kinds, ["stall", "kill"], "{s}");
    let (plant, agents) = pids(&s);
    o.assert_clean(&[agents[0], agents[1], plant]);
}

/// A restart (a kill with a duration) of a follower the deployment puts on
/// another host is refused by `up`, before anything starts, with the fault
/// and the host named.
#[test]
fn a_scripted_restart_of_a_remote_follower_is_refused() {
    let _g = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let sc = paper_with(
        dir.path(),
        "remote-restart",
        "[[faults]]\nkind = \"kill\"\nagent = 4\nat = 0.2\nduration = 0.2\n",
    );
    let (mut o, _) = up_deployed(dir.path(), &sc, DEPLOY, "lockstep", "0.5");
    let st = o.wait(Duration::from_secs(30));
    assert_eq!(st.code(), Some(1), "{}", o.output());
    assert!(
        o.output()
            .contains("faults[1]: a kill with a duration (a restart) of follower 4"),
        "{}",
        o.output()
    );
    assert!(o.output().contains("on host `lab2`"), "{}", o.output());
}
