//! Every zenoh configuration shipped in `deploy/zenoh/` parses as a zenoh 1.x config, and the
//! properties the deployment guide promises (scouting off, explicit endpoints) hold.

use std::path::PathBuf;

fn deploy_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh")
}

#[test]
fn every_zenoh_config_in_deploy_loads() {
    let mut seen = 0;
    for entry in std::fs::read_dir(deploy_dir()).expect("deploy/zenoh exists") {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("json5") {
            continue;
        }
        let config = zenoh::Config::from_file(&path)
            .unwrap_or_else(|e| panic!("{} does not load: {e}", path.display()));
        let multicast = config
            .get_json("scouting/multicast/enabled")
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(
            multicast,
            "false",
            "{}: multicast scouting must be off",
            path.display()
        );
        let connect = config.get_json("connect/endpoints").unwrap();
        let listen = config.get_json("listen/endpoints").unwrap();
        assert!(
            connect != "[]" || listen != "[]",
            "{}: names no endpoint",
            path.display()
        );
        seen += 1;
    }
    assert!(seen >= 6, "expected the shipped configs, found {seen}");
}
