//! The deployment file (`orchestrator up --deploy FILE`): which followers
//! run on which host. Hosts are named by an id, never by an address (the
//! address is given when a host joins), so the file stays portable.
//!
//! ```toml
//! plant = "base"          # the host of the plant and of `orchestrator up`
//!
//! [hosts.base]            # followers named nowhere run on the plant's host
//! [hosts.lab2]
//! followers = [3, 4]      # 1-based, as everywhere
//! ```
//!
//! A separate file rather than a table of the scenario: the scenario a
//! joining host must hold (compared by a digest of the resolved scenario) stays
//! the same however the swarm is split, and one scenario can be split in
//! several ways without editing it.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::collect;
use super::ctx::{Ctx, Kind};
use crate::diag::did_you_mean;
use crate::ScenarioError;

/// Which followers run on which host.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Deployment {
    /// The host of the plant (and of `orchestrator up`).
    pub plant_host: String,
    /// Every host of the file, in file order, with its followers (0-based,
    /// ascending); the plant's host also holds every follower named nowhere.
    pub hosts: Vec<HostPlan>,
}

/// One host of a deployment.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HostPlan {
    pub id: String,
    /// 0-based follower indices.
    pub followers: Vec<usize>,
}

impl Deployment {
    /// Every follower of a run of `n` on one host, `id`.
    pub fn single(id: &str, n: usize) -> Self {
        Deployment {
            plant_host: id.to_string(),
            hosts: vec![HostPlan {
                id: id.to_string(),
                followers: (0..n).collect(),
            }],
        }
    }

    /// The host follower `i` (0-based) runs on.
    pub fn host_of(&self, i: usize) -> &str {
        self.hosts
            .iter()
            .find(|h| h.followers.contains(&i))
            .map_or(self.plant_host.as_str(), |h| h.id.as_str())
    }

    /// Whether follower `i` runs on the plant's host.
    pub fn on_plant_host(&self, i: usize) -> bool {
        self.host_of(i) == self.plant_host
    }

    /// The hosts other than the plant's that run at least one follower.
    pub fn remote_hosts(&self) -> impl Iterator<Item = &HostPlan> {
        self.hosts
            .iter()
            .filter(|h| h.id != self.plant_host && !h.followers.is_empty())
    }

    /// The host named `id`, if the deployment has it.
    pub fn host(&self, id: &str) -> Option<&HostPlan> {
        self.hosts.iter().find(|h| h.id == id)
    }

    /// The directed estimate links `(from, to)` (0-based) whose ends run on
    /// different hosts: those a bridge carries.
    pub fn crossing_links(&self, graph: &crate::Graph, n: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for to in 0..n {
            for from in graph.neighbours(to) {
                if self.host_of(from) != self.host_of(to) {
                    out.push((from, to));
                }
            }
        }
        out
    }

    /// The ids of every host, in file order (for messages).
    pub fn host_ids(&self) -> Vec<&str> {
        self.hosts.iter().map(|h| h.id.as_str()).collect()
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileDeployment {
    plant: String,
    hosts: BTreeMap<String, FileHost>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileHost {
    #[serde(default)]
    followers: Vec<i64>,
}

/// Longest host id.
const MAX_HOST_ID: usize = 64;

/// Read and validate the deployment file at `path` for a scenario of
/// `n_followers`.
pub fn load_deployment(path: &Path, n_followers: usize) -> Result<Deployment, ScenarioError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|reason| ScenarioError::Io {
        file: file.clone(),
        reason,
    })?;
    let text = super::decode(bytes, &file)?;
    parse_deployment(&text, &file, n_followers)
}

/// Validate deployment text; `origin` names the file in errors. Every
/// error of the file is reported at once.
pub fn parse_deployment(
    text: &str,
    origin: &str,
    n_followers: usize,
) -> Result<Deployment, ScenarioError> {
    let doc = toml_edit::Document::parse(text).map_err(|e| super::malformed(text, origin, &e))?;
    let ctx = Ctx {
        text,
        origin,
        doc: doc.as_item(),
    };
    let schema = collect::deserialize::<FileDeployment>(&ctx);
    let Some(file) = schema.file.filter(|_| schema.errors.is_empty()) else {
        return Err(super::collected(schema.errors));
    };
    let mut errors = Vec::new();
    let hosts = resolve_hosts(&ctx, &file, n_followers, &mut errors);
    if !hosts.iter().any(|h| h.id == file.plant) {
        let ids: Vec<&str> = hosts.iter().map(|h| h.id.as_str()).collect();
        let mut e = ctx.invalid(
            "plant",
            format!(
                "unknown host `{}`: the file's hosts are {}",
                file.plant,
                quoted(&ids)
            ),
        );
        set_help(&mut e, did_you_mean(&file.plant, ids.iter().copied()));
        errors.push(e);
    }
    if !errors.is_empty() {
        return Err(super::collected(errors));
    }
    Ok(Deployment {
        plant_host: file.plant,
        hosts,
    })
}

/// The hosts in file order with their followers; errors for bad ids,
/// followers outside the scenario and followers on two hosts.
fn resolve_hosts(
    ctx: &Ctx<'_>,
    file: &FileDeployment,
    n: usize,
    errors: &mut Vec<ScenarioError>,
) -> Vec<HostPlan> {
    // File order (the map is sorted): the `hosts` table's keys as written.
    let order: Vec<String> = ctx
        .doc
        .get("hosts")
        .and_then(|h| h.as_table_like())
        .map(|t| t.iter().map(|(k, _)| k.to_string()).collect())
        .unwrap_or_default();
    // Follower (0-based) → (host, 1-based position in its list).
    let mut placed: BTreeMap<usize, (String, usize)> = BTreeMap::new();
    let mut hosts = Vec::new();
    for id in order {
        let Some(h) = file.hosts.get(&id) else {
            continue;
        };
        if let Err(message) = check_host_id(&id) {
            let mut e = ctx.error_at(
                Kind::Invalid,
                host_key_span(ctx, &id),
                format!("hosts.{id}"),
                message,
                None,
            );
            set_help(&mut e, Some(
                "a host is named by an id (letters, digits, `-`, `_`); its address is given when \
                 it joins: `orchestrator join --connect tcp/HOST:PORT --host ID`"
                    .into(),
            ));
            errors.push(e);
        }
        let mut followers = Vec::new();
        for (pos, &f) in h.followers.iter().enumerate() {
            let path = format!("hosts.{id}.followers[{}]", pos + 1);
            let i = match usize::try_from(f) {
                Ok(f) if (1..=n).contains(&f) => f - 1,
                _ => {
                    errors.push(ctx.invalid(
                        &path,
                        format!("follower {f} does not exist: the scenario has followers 1..={n}"),
                    ));
                    continue;
                }
            };
            if let Some((other, other_pos)) = placed.get(&i) {
                let mut e = ctx.invalid(
                    &path,
                    if *other == id {
                        format!("follower {f} is listed twice on host `{id}`")
                    } else {
                        format!("follower {f} is on two hosts: `{other}` and `{id}`")
                    },
                );
                set_help(&mut e, Some(format!(
                    "a follower runs on one host; it is already at hosts.{other}.followers[{other_pos}]"
                )));
                errors.push(e);
                continue;
            }
            placed.insert(i, (id.clone(), pos + 1));
            followers.push(i);
        }
        followers.sort_unstable();
        hosts.push(HostPlan {
            id: id.clone(),
            followers,
        });
    }
    hosts
}

/// A host id: 1..=64 ASCII letters, digits, `-` or `_` (it is part of
/// key expressions and file names; an address is refused with its reason).
pub fn check_host_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > MAX_HOST_ID {
        return Err(format!("a host id has 1 to {MAX_HOST_ID} characters"));
    }
    if id.contains(['.', ':', '/', '[']) {
        return Err(format!("`{id}` looks like an address, not a host id"));
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(format!(
            "`{id}`: a host id may hold only letters, digits, `-` and `_`"
        ));
    }
    Ok(())
}

/// The span of host `id`'s key (its `[hosts.ID]` header or `ID = …`).
fn host_key_span(ctx: &Ctx<'_>, id: &str) -> Range<usize> {
    let hosts = ctx.doc.get("hosts");
    let key_span = hosts
        .and_then(|h| h.as_table_like())
        .and_then(|t| t.get_key_value(id))
        .and_then(|(k, _)| k.span());
    key_span
        .or_else(|| hosts.and_then(|h| h.span()))
        .unwrap_or(0..0)
}

fn set_help(e: &mut ScenarioError, help: Option<String>) {
    if let ScenarioError::Invalid { help: h, .. } = e {
        *h = help;
    }
}

fn quoted(ids: &[&str]) -> String {
    if ids.is_empty() {
        return "none".into();
    }
    ids.iter()
        .map(|i| format!("`{i}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Deployment, ScenarioError> {
        parse_deployment(text, "deploy.toml", 4)
    }

    fn only_error(text: &str) -> (usize, String, String, Option<String>) {
        let e = parse(text).expect_err("must be refused");
        let all = e.errors();
        assert_eq!(all.len(), 1, "{e}");
        match all[0] {
            ScenarioError::Invalid {
                line,
                field,
                message,
                help,
                ..
            }
            | ScenarioError::Syntax {
                line,
                field,
                message,
                help,
                ..
            } => (*line, field.clone(), message.clone(), help.clone()),
            other => panic!("unexpected {other}"),
        }
    }

    const GOOD: &str = "plant = \"base\"\n\n[hosts.base]\n[hosts.lab2]\nfollowers = [4, 3]\n";

    #[test]
    fn a_split_resolves_to_hosts_and_followers() {
        let d = parse(GOOD).expect("valid");
        assert_eq!(d.plant_host, "base");
        assert_eq!(d.host_ids(), ["base", "lab2"]);
        assert_eq!(
            d.host("lab2").map(|h| h.followers.clone()),
            Some(vec![2, 3])
        );
        assert_eq!(d.host_of(0), "base");
        assert_eq!(d.host_of(3), "lab2");
        assert!(d.on_plant_host(1) && !d.on_plant_host(2));
        let remote: Vec<_> = d.remote_hosts().map(|h| h.id.as_str()).collect();
        assert_eq!(remote, ["lab2"]);
        assert_eq!(Deployment::single("here", 2).remote_hosts().count(), 0);
    }

    #[test]
    fn an_unknown_plant_host_is_located_with_a_suggestion() {
        let (line, field, message, help) =
            only_error(&GOOD.replace("plant = \"base\"", "plant = \"bsae\""));
        assert_eq!((line, field.as_str()), (1, "plant"));
        assert!(message.contains("unknown host `bsae`"), "{message}");
        assert_eq!(help.as_deref(), Some("did you mean `base`?"));
    }

    #[test]
    fn a_follower_on_two_hosts_points_at_the_second() {
        let text = format!("{GOOD}[hosts.lab3]\nfollowers = [2, 3]\n");
        let (line, field, message, help) = only_error(&text);
        assert_eq!(line, 7);
        assert_eq!(field, "hosts.lab3.followers[2]");
        assert!(
            message.contains("follower 3 is on two hosts: `lab2` and `lab3`"),
            "{message}"
        );
        assert!(help.is_some_and(|h| h.contains("hosts.lab2.followers[2]")));
        let (_, _, message, _) = only_error(&GOOD.replace("[4, 3]", "[4, 3, 4]"));
        assert!(message.contains("listed twice on host `lab2`"), "{message}");
    }

    #[test]
    fn followers_outside_the_scenario_and_addresses_are_refused() {
        let (line, field, message, _) = only_error(&GOOD.replace("[4, 3]", "[5]"));
        assert_eq!((line, field.as_str()), (5, "hosts.lab2.followers[1]"));
        assert!(message.contains("followers 1..=4"), "{message}");
        let (_, _, message, _) = only_error(&GOOD.replace("[4, 3]", "[0]"));
        assert!(message.contains("follower 0 does not exist"), "{message}");
        let text = GOOD.replace("[hosts.lab2]", "[hosts.\"10.0.0.2\"]");
        let (line, _, message, help) = only_error(&text);
        assert_eq!(line, 4);
        assert!(message.contains("looks like an address"), "{message}");
        assert!(help.is_some_and(|h| h.contains("--connect")));
    }

    #[test]
    fn every_error_is_reported_and_unknown_keys_are_syntax_errors() {
        let text = "plant = \"x\"\n[hosts.a]\nfollowers = [9]\n[hosts.b]\nfolowers = [1]\n";
        let e = parse(text).expect_err("refused");
        assert_eq!(e.errors().len(), 1, "schema errors first: {e}");
        assert!(
            e.to_string().contains("deploy.toml:5:1: hosts.b.folowers"),
            "{e}"
        );
        let text = "plant = \"x\"\n[hosts.a]\nfollowers = [9]\n";
        let e = parse(text).expect_err("refused");
        let lines: Vec<String> = e.errors().iter().map(|e| e.to_string()).collect();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(lines[0].starts_with("deploy.toml:1:1: plant"), "{lines:?}");
        assert!(lines[1].starts_with("deploy.toml:3:"), "{lines:?}");
    }
}
