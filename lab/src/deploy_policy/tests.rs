use super::*;
use teleop_protocol::auth::files::public_key_line;
use teleop_protocol::auth::Identity;

fn key(comment: &str) -> String {
    public_key_line(&Identity::generate().public(), comment)
}

/// Two robots (alpha with both arms, bravo with its left), three operators: alice commands
/// alpha's left arm and watches bravo, bob commands alpha's right and bravo's left, carol
/// only watches alpha.
fn lab() -> String {
    format!(
        r#"
router = ["127.0.0.1"]

[[robot]]
name = "alpha"

[[robot]]
name = "bravo"
arms = ["left"]

[[operator]]
name = "alice"
key = "{}"
command = ["alpha/left"]
watch = ["bravo"]

[[operator]]
name = "bob"
key = "{}"
command = ["alpha/right", "bravo/left"]

[[operator]]
name = "carol"
watch = ["alpha"]
"#,
        key("alice"),
        key("bob")
    )
}

fn err(text: &str) -> String {
    Policy::from_toml(text).unwrap_err().to_string()
}

#[test]
fn a_valid_policy_resolves_grants_per_arm() {
    let p = Policy::from_toml(&lab()).unwrap();
    assert_eq!(p.arms().len(), 3);
    let alice = &p.operators[0];
    assert_eq!(
        alice.command,
        BTreeSet::from([("alpha".to_owned(), Arm::Left)])
    );
    assert_eq!(
        alice.watch,
        BTreeSet::from([("bravo".to_owned(), Arm::Left)])
    );
    let carol = &p.operators[2];
    assert!(carol.command.is_empty());
    assert_eq!(carol.watch.len(), 2);
    assert_eq!(p.commanders("alpha", Arm::Right)[0].name, "bob");
}

#[test]
fn bad_policies_are_refused_naming_the_problem() {
    let k = key("x");
    let cases: Vec<(String, &str)> = vec![
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha\", \"ghost/left\"]\n"),
            "grant \"ghost/left\" names robot \"ghost\", which the policy does not list",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha\"]\n[[operator]]\nname = \"a\"\nwatch = [\"alpha\"]\n"),
            "operator \"a\" is listed twice",
        ),
        (
            "[[robot]]\nname = \"alpha\"\narms = [\"left\", \"middle\"]\n".to_owned(),
            "robot \"alpha\": \"middle\" is not an arm of a Baxter",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha/middle\"]\n"),
            "names arm \"middle\", which robot \"alpha\" does not have (its arms: left, right)",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\narms = [\"left\"]\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha/right\"]\n"),
            "names arm \"right\", which robot \"alpha\" does not have (its arms: left)",
        ),
        (
            "[[robot]]\nname = \"alpha\"\n[[robot]]\nname = \"alpha\"\n".to_owned(),
            "robot \"alpha\" is listed twice",
        ),
        (
            "[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\ncommand = [\"alpha/left\"]\n".to_owned(),
            "operator \"a\" may command alpha/left but has no `key`",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha/left\"]\n"),
            "arm alpha/right has no operator who may command it",
        ),
        (
            format!("[[robot]]\nname = \"al*\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha\"]\n"),
            "robot name \"al*\" must be",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha/left/cmd\"]\n"),
            "grant \"alpha/left/cmd\" must be",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha\"]\n[[operator]]\nname = \"b\"\nkey = \"{k}\"\ncommand = [\"alpha\"]\n"),
            "operators \"a\" and \"b\" have the same key",
        ),
        (
            "[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"teleop-x25519 12 a\"\ncommand = [\"alpha\"]\n".to_owned(),
            "operator \"a\": ",
        ),
        (
            format!("[[robot]]\nname = \"alpha\"\n[[operator]]\nname = \"a\"\nkey = \"{k}\"\ncommand = [\"alpha\"]\n[[operator]]\nname = \"b\"\n"),
            "operator \"b\" has no grant",
        ),
        (
            "[[robot]]\nname = \"alpha\"\nsize = 3\n".to_owned(),
            "unknown field `size`",
        ),
        ("".to_owned(), "the policy lists no robot"),
    ];
    for (text, expected) in cases {
        let e = err(&text);
        assert!(e.contains(expected), "{text}\n→ {e}\nexpected: {expected}");
    }
}

#[test]
fn the_router_gives_each_subject_exactly_its_arms() {
    let p = Policy::from_toml(&lab()).unwrap();
    let config = router_config(&p);
    let acl = &config["access_control"];
    assert_eq!(acl["default_permission"], "deny");
    let rules: std::collections::BTreeMap<&str, &serde_json::Value> = acl["rules"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["id"].as_str().unwrap(), r))
        .collect();
    let policy_of = |id: &str| -> Vec<&serde_json::Value> {
        let pol = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == id)
            .unwrap_or_else(|| panic!("no policy {id}"));
        pol["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| rules[r.as_str().unwrap()])
            .collect()
    };
    // Every key a subject may touch, with its flow and message.
    let grants = |id: &str| -> BTreeSet<(String, String, String)> {
        policy_of(id)
            .into_iter()
            .flat_map(|r| {
                let flow = r["flows"][0].as_str().unwrap().to_owned();
                let msgs: Vec<String> = r["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|m| m.as_str().unwrap().to_owned())
                    .collect();
                let keys: Vec<String> = r["key_exprs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|k| k.as_str().unwrap().to_owned())
                    .collect();
                msgs.into_iter().flat_map(move |m| {
                    let flow = flow.clone();
                    keys.clone()
                        .into_iter()
                        .map(move |k| (flow.clone(), m.clone(), k))
                })
            })
            .collect()
    };
    let alice = grants("operator-alice");
    let put = |k: &str| ("ingress".to_owned(), "put".to_owned(), k.to_owned());
    let reads = |k: &str| ("egress".to_owned(), "put".to_owned(), k.to_owned());
    assert!(alice.contains(&put("teleop/v6/alpha/left/cmd")));
    assert!(!alice.contains(&put("teleop/v6/alpha/right/cmd")));
    assert!(!alice.contains(&put("teleop/v6/bravo/left/cmd")));
    assert!(alice.contains(&reads("teleop/v6/bravo/left/state")));
    assert!(!alice.contains(&reads("teleop/v6/alpha/right/state")));
    // A watcher sends nothing but declarations and never receives the commands.
    let carol = grants("operator-carol");
    assert!(carol
        .iter()
        .all(|(f, m, _)| f == "egress" || m.starts_with("declare") || m == "liveliness_query"));
    assert!(carol
        .iter()
        .all(|(_, _, k)| k.starts_with("teleop/v6/alpha/")));
    assert!(!carol.iter().any(|(_, _, k)| k.ends_with("/cmd")));
    assert!(carol.contains(&reads("teleop/v6/alpha/right/state")));
    // Each robot's slaves: only their own arms.
    let bravo = grants("slave-bravo");
    assert!(bravo
        .iter()
        .all(|(_, _, k)| k.starts_with("teleop/v6/bravo/left/")));
    assert!(bravo.contains(&reads("teleop/v6/bravo/left/cmd")));
    // No wildcard outside the masters' tokens, no admin space.
    for (_, r) in rules {
        for k in r["key_exprs"].as_array().unwrap() {
            let k = k.as_str().unwrap();
            assert!(k.starts_with("teleop/v6/"), "{k}");
            assert!(
                !k.contains("**") && (!k.contains('*') || k.ends_with("alive/master/*")),
                "{k}"
            );
        }
    }
    // zenoh itself reads it.
    let text = serde_json::to_string(&config).unwrap();
    zenoh::Config::from_json5(&text).unwrap();
}

#[test]
fn each_slave_lists_exactly_the_operators_of_its_arm() {
    let text = lab();
    let p = Policy::from_toml(&text).unwrap();
    let files = generate(&p, "lab.toml");
    let names: Vec<&str> = files.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "zenohd.json5",
            "slave-alpha-left.toml",
            "slave-alpha-right.toml",
            "slave-bravo-left.toml",
            "certificates.txt",
            "make-certs.sh"
        ]
    );
    let key_of = |name: &str| {
        p.operators
            .iter()
            .find(|o| o.name == name)
            .unwrap()
            .key
            .clone()
            .unwrap()
    };
    for (file, side, who) in [
        ("slave-alpha-left.toml", Arm::Left, vec!["alice"]),
        ("slave-alpha-right.toml", Arm::Right, vec!["bob"]),
        ("slave-bravo-left.toml", Arm::Left, vec!["bob"]),
    ] {
        let f = files.iter().find(|f| f.name == file).unwrap();
        let raw = teleop_slave::config::RawConfig::from_toml(&f.text).unwrap();
        let cfg = raw.validate(side.side()).unwrap();
        assert_eq!(cfg.robot, file.split('-').nth(1).unwrap());
        let expected: Vec<teleop_protocol::PublicKey> = who
            .iter()
            .map(|w| {
                teleop_protocol::auth::files::parse_public_key(&key_of(w), "k")
                    .unwrap()
                    .0
            })
            .collect();
        let got: Vec<teleop_protocol::PublicKey> =
            cfg.authorized_operators.iter().map(|(k, _)| *k).collect();
        assert_eq!(got, expected, "{file}");
    }
    let certs = certificates(&p);
    let cns: Vec<&str> = certs.iter().map(|c| c.common_name.as_str()).collect();
    assert_eq!(
        cns,
        [
            "teleop-router",
            "teleop-slave-alpha",
            "teleop-slave-bravo",
            "teleop-master-alice",
            "teleop-master-bob",
            "teleop-master-carol"
        ]
    );
    let script = make_certs_script(&p);
    assert!(
        script.contains("--router 127.0.0.1 \\\n    --robot alpha"),
        "{script}"
    );
    assert!(script.contains("--operator carol\n"), "{script}");
}
