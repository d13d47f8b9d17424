use super::*;

const PAPER: &str = include_str!("../../scenarios/paper.toml");

fn edit(from: &str, to: &str) -> String {
    assert!(PAPER.contains(from), "{from}");
    PAPER.replacen(from, to, 1)
}

#[test]
fn probe() {
    let cases = [
        edit("k3 = 0.2", "k3 = 0.05"),
        edit("k3 = 0.2", "k3 = 0.2\nfoo = 1"),
        edit("mass = 1.0", "mass = \"x\""),
        edit("mass = 1.0", "mass = nan"),
        edit("eta3 = 0.5", "eta3 = -inf"),
        edit("dt = 0.001", "dt = 0.001 ="),
        edit("dt = 0.001 ", ""),
        edit("[scenario]", "[scenariox]"),
        edit("kind = \"helix\"", "kind = \"helx\""),
        edit("climb_rate = 0.5", "climb_rate = 0.5\nvelocity = [1,2,3]"),
        edit("edges = [[1, 3], [2, 3], [2, 4]]", "edges = [[1, 3], [2, 3]]"),
        edit("edges = [[1, 3], [2, 3], [2, 4]]", "edges = [[1, 3], [3, 1], [2, 4]]"),
        edit("p0 = [30.0, 65.0, 3.0]", "p0 = [47.0, 84.0, 10.0]"),
        edit("position = [[95.0, -0.06], [15.0, 0.0, 0.001], [100.0, -0.089]]", "position = [[95.0, -0.06], [15.0, 0.0, 0.001], [100.0, nan]]"),
        edit("offset = [-3.0, 3.0, 0.0]", "offset = [-3.0, 3.0]"),
        edit("u_max = 15.0", "u_max = [1, 2, -3]"),
        edit("m2 = 2.0", "m2 = 1.0"),
        edit("[runtime]", "[runtime]\n[runtime]"),
        edit("axis = \"x\"", "axis = \"w\""),
        edit("leader_edges = [1, 2]", "leader_edges = [1, 5]"),
        edit("leader_edges = [1, 2]", "leader_edges = []"),
        edit("center = [47.0, 86.0, 10.0]\n", ""),
        edit("radius = 5.0\n", ""),
        edit("delta2 = 0.05", "delta2 = 1.05"),
        edit("\n[observer]\nk1 = 1.5\nk2 = 1.5\nk3 = 0.2", "\n[observer]\nk1 = 1.5\nk2 = 1.5\n").replace("radius = 25.0", "radius = 250.0"),
        PAPER.replace("[[followers]]", "[[followersx]]"),
    ];
    for c in &cases {
        match parse(c, "paper.toml") {
            Ok(_) => println!("OK?!"),
            Err(e) => println!("{e}"),
        }
    }
    let empty = parse("", "e.toml").unwrap_err();
    println!("{empty}");
    let e = parse("[scenario]\nname='a'\ndt=1\nduration=2\n", "e.toml").unwrap_err();
    println!("{e}");
}
#[test]
fn probe2() {
    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct A { scenario: toml::Value, leader: toml::Value }
    for t in ["", "\n\n", "[scenario]\nname='a'\ndt=1\nduration=2\n", "x=1\n[scenario]\nname='a'\n", "# c\n[scenario]\nname='a'\n"] {
        let e = toml::from_str::<A>(t).unwrap_err();
        println!("{:?} {:?} len={}", e.message(), e.span(), t.len());
    }
}
