//! The router's configuration from a policy: zenoh 1.x `access_control` with default deny,
//! one subject per certificate common name and one policy per subject, each naming the rules
//! of exactly the arms its grants give.
//!
//! What each role may send and receive is the table of deploy/README.md (the shipped
//! `wan-router.json5`), written here once per arm instead of with a `*` for the arm, since
//! a policy gives arms one by one. A watcher gets only what reading the states needs
//! (subscribing to `state` and seeing the slave's token): not the commands, whose poses are
//! the operator's, and nothing it could send to the robot. Ingress is what a client sends,
//! egress what the router forwards to it; with default deny both are filtered, so each
//! message appears once for its sender and once for its receiver.

use serde_json::{json, Value};

use super::{ArmRef, Policy};

/// What one rule allows: flow, messages, key suffixes under the arm's prefix.
struct Allow {
    name: &'static str,
    flow: &'static str,
    messages: &'static [&'static str],
    keys: &'static [&'static str],
}

const LIVELINESS_WATCH: &[&str] = &["declare_liveliness_subscriber", "liveliness_query"];
const TO_SLAVE: &[&str] = &["cmd", "probe", "release"];
const TO_MASTER: &[&str] = &["state", "probe_reply"];

/// A master's messages: the commands of its session and everything the handshake needs.
const COMMANDER: &[Allow] = &[
    Allow {
        name: "put",
        flow: "ingress",
        messages: &["put"],
        keys: TO_SLAVE,
    },
    Allow {
        name: "query",
        flow: "ingress",
        messages: &["query"],
        keys: &["hello"],
    },
    Allow {
        name: "token",
        flow: "ingress",
        messages: &["liveliness_token"],
        keys: &["alive/master/*"],
    },
    Allow {
        name: "subscribe",
        flow: "ingress",
        messages: &["declare_subscriber"],
        keys: TO_MASTER,
    },
    Allow {
        name: "watch",
        flow: "ingress",
        messages: LIVELINESS_WATCH,
        keys: &["alive/slave"],
    },
    Allow {
        name: "get-put",
        flow: "egress",
        messages: &["put"],
        keys: TO_MASTER,
    },
    Allow {
        name: "get-hello",
        flow: "egress",
        messages: &["declare_queryable", "reply"],
        keys: &["hello"],
    },
    Allow {
        name: "get-token",
        flow: "egress",
        messages: &["liveliness_token"],
        keys: &["alive/slave"],
    },
    Allow {
        name: "get-subscribe",
        flow: "egress",
        messages: &["declare_subscriber"],
        keys: TO_SLAVE,
    },
    Allow {
        name: "get-watch",
        flow: "egress",
        messages: LIVELINESS_WATCH,
        keys: &["alive/master/*"],
    },
];

/// A watcher's messages: the states and whether the slave is there, nothing else.
const WATCHER: &[Allow] = &[
    Allow {
        name: "subscribe",
        flow: "ingress",
        messages: &["declare_subscriber"],
        keys: &["state"],
    },
    Allow {
        name: "watch",
        flow: "ingress",
        messages: LIVELINESS_WATCH,
        keys: &["alive/slave"],
    },
    Allow {
        name: "get-put",
        flow: "egress",
        messages: &["put"],
        keys: &["state"],
    },
    Allow {
        name: "get-token",
        flow: "egress",
        messages: &["liveliness_token"],
        keys: &["alive/slave"],
    },
];

/// A slave's messages: the states of its arm and everything the masters' side needs.
const SLAVE: &[Allow] = &[
    Allow {
        name: "put",
        flow: "ingress",
        messages: &["put"],
        keys: TO_MASTER,
    },
    Allow {
        name: "hello",
        flow: "ingress",
        messages: &["declare_queryable", "reply"],
        keys: &["hello"],
    },
    Allow {
        name: "token",
        flow: "ingress",
        messages: &["liveliness_token"],
        keys: &["alive/slave"],
    },
    Allow {
        name: "subscribe",
        flow: "ingress",
        messages: &["declare_subscriber"],
        keys: TO_SLAVE,
    },
    Allow {
        name: "watch",
        flow: "ingress",
        messages: LIVELINESS_WATCH,
        keys: &["alive/master/*"],
    },
    Allow {
        name: "get-put",
        flow: "egress",
        messages: &["put"],
        keys: TO_SLAVE,
    },
    Allow {
        name: "get-query",
        flow: "egress",
        messages: &["query"],
        keys: &["hello"],
    },
    Allow {
        name: "get-token",
        flow: "egress",
        messages: &["liveliness_token"],
        keys: &["alive/master/*"],
    },
    Allow {
        name: "get-subscribe",
        flow: "egress",
        messages: &["declare_subscriber"],
        keys: TO_MASTER,
    },
    Allow {
        name: "get-watch",
        flow: "egress",
        messages: LIVELINESS_WATCH,
        keys: &["alive/slave"],
    },
];

/// The rules of `role` on `arm`, appended to `rules`; returns their ids.
fn rules_for(role: &str, table: &[Allow], arm: ArmRef<'_>, rules: &mut Vec<Value>) -> Vec<String> {
    let prefix = arm.keys().prefix().to_owned();
    table
        .iter()
        .map(|a| {
            let id = format!("{role}-{}-{}-{}", arm.robot, arm.arm, a.name);
            let keys: Vec<String> = a.keys.iter().map(|k| format!("{prefix}/{k}")).collect();
            rules.push(json!({
                "id": id,
                "permission": "allow",
                "flows": [a.flow],
                "messages": a.messages,
                "key_exprs": keys,
            }));
            id
        })
        .collect()
}

/// The common name of operator `name`'s certificate (deploy/certs/make-certs.sh).
pub(super) fn master_cn(name: &str) -> String {
    format!("teleop-master-{name}")
}

/// The common name of robot `name`'s slaves' certificate.
pub(super) fn slave_cn(name: &str) -> String {
    format!("teleop-slave-{name}")
}

/// The `access_control` block of the router.
fn access_control(policy: &Policy) -> Value {
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    // Each arm's rules once per role, shared by every subject that has them.
    let mut commander_ids = std::collections::BTreeMap::new();
    let mut watcher_ids = std::collections::BTreeMap::new();
    let mut slave_ids = std::collections::BTreeMap::<&str, Vec<String>>::new();
    for arm in policy.arms() {
        commander_ids.insert(arm, rules_for("command", COMMANDER, arm, &mut rules));
        watcher_ids.insert(arm, rules_for("watch", WATCHER, arm, &mut rules));
        slave_ids
            .entry(arm.robot)
            .or_default()
            .extend(rules_for("slave", SLAVE, arm, &mut rules));
    }
    for robot in &policy.robots {
        let id = format!("slave-{}", robot.name);
        subjects.push(json!({ "id": id, "cert_common_names": [slave_cn(&robot.name)] }));
        policies
            .push(json!({ "id": id, "subjects": [id], "rules": slave_ids[robot.name.as_str()] }));
    }
    for op in &policy.operators {
        let id = format!("operator-{}", op.name);
        let mut ids = Vec::new();
        for (robot, side) in &op.command {
            ids.extend(
                commander_ids[&ArmRef {
                    robot,
                    arm: side.as_str(),
                }]
                    .iter()
                    .cloned(),
            );
        }
        for (robot, side) in &op.watch {
            ids.extend(
                watcher_ids[&ArmRef {
                    robot,
                    arm: side.as_str(),
                }]
                    .iter()
                    .cloned(),
            );
        }
        subjects.push(json!({ "id": id, "cert_common_names": [master_cn(&op.name)] }));
        policies.push(json!({ "id": id, "subjects": [id], "rules": ids }));
    }
    // A rule no policy names (the watch rules of an arm nobody only watches) is noise.
    let used: std::collections::BTreeSet<String> = policies
        .iter()
        .flat_map(|p| p["rules"].as_array().into_iter().flatten())
        .filter_map(|r| r.as_str().map(str::to_owned))
        .collect();
    rules.retain(|r| r["id"].as_str().is_some_and(|id| used.contains(id)));
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The router's whole configuration (zenohd `--config`): router mode, QUIC with mutual TLS
/// only (as `wan-router.json5`: zenoh's `tls/` link is unsound, zenoh issue #2557), no
/// scouting, the admin space closed, and the policy's access control.
pub fn router_config(policy: &Policy) -> Value {
    let cert = |f: &str| format!("{}/{f}", policy.cert_dir.trim_end_matches('/'));
    json!({
        "mode": "router",
        "listen": { "endpoints": [policy.listen] },
        "connect": { "endpoints": [] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "adminspace": { "permissions": { "read": false, "write": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate": cert("ca.pem"),
            "listen_private_key": cert("router-key.pem"),
            "listen_certificate": cert("router.pem"),
            "enable_mtls": true,
            "verify_name_on_connect": true,
            "close_link_on_expiration": true,
        } } },
        "access_control": access_control(policy),
    })
}
