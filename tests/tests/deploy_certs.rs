//! `deploy/certs/make-certs.sh` issues what the deployment needs, as `deploy/README.md` says:
//! a CA; one certificate per role and per operator with the common names the access-control
//! rules match (`teleop-router`, `teleop-slave-<robot>`, `teleop-master-<name>`); client
//! authentication for masters and slaves, server authentication for the router (and for a
//! slave that listens on a LAN); the router's names in its subjectAltName; private keys of
//! mode 0600; the CA reused to add an operator later; nothing ever overwritten; an already
//! expired certificate on request (for the tests of the router); and a clear message with
//! exit code 2 on bad input. Needs `openssl` (see `deploy_common`).

mod deploy_common;

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::Command;

use deploy_common::{make_certs, openssl, run_make_certs};

/// `openssl x509 -noout ARGS -in FILE`, as text.
fn x509(openssl: &Path, file: &Path, args: &[&str]) -> String {
    let out = Command::new(openssl)
        .args(["x509", "-noout", "-in"])
        .arg(file)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "openssl x509 {}: {out:?}",
        file.display()
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `openssl verify -CAfile CA FILE`: Ok, or openssl's complaint.
fn verify(openssl: &Path, ca: &Path, file: &Path) -> Result<(), String> {
    let out = Command::new(openssl)
        .args(["verify", "-CAfile"])
        .arg(ca)
        .arg(file)
        .output()
        .unwrap();
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ))
    }
}

/// What a certificate must say: (file stem, common name, extended key usages present, those
/// absent, subjectAltNames).
type Expected = (
    &'static str,
    &'static str,
    &'static [&'static str],
    &'static [&'static str],
    &'static [&'static str],
);

fn mode(path: &Path) -> u32 {
    std::fs::metadata(path).unwrap().permissions().mode() & 0o777
}

#[test]
fn issues_one_certificate_per_role_and_operator_with_the_right_uses() {
    let Some(openssl) = openssl("issues_one_certificate_per_role_and_operator") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("ca");
    make_certs(
        &d,
        &[
            "--router",
            "router.example.org",
            "--router",
            "192.0.2.10",
            "--robot",
            "baxter",
            "--operator",
            "alice",
            "--operator",
            "bob",
        ],
    );
    assert_eq!(mode(&d), 0o700, "the CA's folder is private");
    let ca = d.join("ca.pem");
    let ca_text = x509(
        &openssl,
        &ca,
        &["-subject", "-ext", "basicConstraints,keyUsage"],
    );
    assert!(ca_text.contains("CN = teleop-ca"), "{ca_text}");
    assert!(ca_text.contains("CA:TRUE"), "{ca_text}");

    let expected: [Expected; 4] = [
        (
            "router",
            "teleop-router",
            &["TLS Web Server Authentication"],
            &["TLS Web Client Authentication"],
            &["DNS:router.example.org", "IP Address:192.0.2.10"],
        ),
        (
            "slave-baxter",
            "teleop-slave-baxter",
            &["TLS Web Client Authentication"],
            &["TLS Web Server Authentication"],
            &[],
        ),
        (
            "master-alice",
            "teleop-master-alice",
            &["TLS Web Client Authentication"],
            &["TLS Web Server Authentication"],
            &[],
        ),
        (
            "master-bob",
            "teleop-master-bob",
            &["TLS Web Client Authentication"],
            &["TLS Web Server Authentication"],
            &[],
        ),
    ];
    for (stem, cn, uses, not_uses, names) in expected {
        let cert = d.join(format!("{stem}.pem"));
        let key = d.join(format!("{stem}-key.pem"));
        verify(&openssl, &ca, &cert).unwrap_or_else(|e| panic!("{stem}: {e}"));
        let text = x509(
            &openssl,
            &cert,
            &[
                "-subject",
                "-ext",
                "extendedKeyUsage,subjectAltName,basicConstraints",
            ],
        );
        assert!(text.contains(&format!("CN = {cn}\n")), "{stem}: {text}");
        assert!(text.contains("CA:FALSE"), "{stem}: {text}");
        for u in uses {
            assert!(text.contains(u), "{stem} lacks {u}: {text}");
        }
        for u in not_uses {
            assert!(!text.contains(u), "{stem} must not have {u}: {text}");
        }
        for n in names {
            assert!(text.contains(n), "{stem} lacks the name {n}: {text}");
        }
        assert!(
            !text.contains("localhost") && !text.contains("127.0.0.1"),
            "{stem} names loopback without being asked: {text}"
        );
        assert_eq!(mode(&key), 0o600, "{stem}-key.pem must be mode 0600");
        assert_eq!(mode(&cert), 0o644, "{stem}.pem");
    }
    assert_eq!(
        mode(&d.join("ca-key.pem")),
        0o600,
        "ca-key.pem must be mode 0600"
    );

    // Adding an operator later reuses the CA; an existing certificate is never overwritten.
    let before = std::fs::read(&ca).unwrap();
    make_certs(&d, &["--operator", "carol"]);
    assert_eq!(std::fs::read(&ca).unwrap(), before, "the CA was replaced");
    verify(&openssl, &ca, &d.join("master-carol.pem")).unwrap();
    let alice = std::fs::read(d.join("master-alice.pem")).unwrap();
    let (code, _, err) = run_make_certs(&["--out", d.to_str().unwrap(), "--operator", "alice"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("refusing to overwrite"), "{err}");
    assert_eq!(std::fs::read(d.join("master-alice.pem")).unwrap(), alice);

    // A certificate from another run's CA does not verify against this one.
    let other = tmp.path().join("other");
    make_certs(&other, &["--operator", "alice"]);
    assert!(verify(&openssl, &ca, &other.join("master-alice.pem")).is_err());
}

#[test]
fn a_slave_that_listens_on_a_lan_also_serves_tls_for_its_name() {
    let Some(openssl) = openssl("a_slave_that_listens_on_a_lan") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("ca");
    make_certs(
        &d,
        &[
            "--robot",
            "baxter",
            "--robot-host",
            "robot-pc.local",
            "--robot-host",
            "10.0.0.2",
        ],
    );
    let text = x509(
        &openssl,
        &d.join("slave-baxter.pem"),
        &["-subject", "-ext", "extendedKeyUsage,subjectAltName"],
    );
    for want in [
        "CN = teleop-slave-baxter",
        "TLS Web Client Authentication",
        "TLS Web Server Authentication",
        "DNS:robot-pc.local",
        "IP Address:10.0.0.2",
    ] {
        assert!(text.contains(want), "lacks {want}: {text}");
    }
    assert!(!d.join("router.pem").exists(), "no router was asked for");
}

#[test]
fn issues_an_expired_certificate_on_request() {
    let Some(openssl) = openssl("issues_an_expired_certificate_on_request") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("ca");
    make_certs(&d, &["--operator", "alice", "--not-after", "1 day ago"]);
    let err = verify(&openssl, &d.join("ca.pem"), &d.join("master-alice.pem")).unwrap_err();
    assert!(err.contains("expired"), "{err}");
    let dates = x509(&openssl, &d.join("master-alice.pem"), &["-dates"]);
    assert!(
        dates.contains("notBefore=") && dates.contains("notAfter="),
        "{dates}"
    );
}

#[test]
fn the_short_form_still_makes_a_router_and_a_slave() {
    // `make-certs.sh HOST DIR`, as the WAN benchmark calls it.
    let Some(openssl) = openssl("the_short_form_still_makes_a_router_and_a_slave") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("ca");
    let (code, out, err) = run_make_certs(&["127.0.0.1", d.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    let text = x509(&openssl, &d.join("router.pem"), &["-ext", "subjectAltName"]);
    assert!(text.contains("IP Address:127.0.0.1"), "{text}");
    assert!(d.join("slave-baxter.pem").exists());
}

#[test]
fn help_and_bad_input() {
    let (code, out, _) = run_make_certs(&["--help"]);
    assert_eq!(code, 0);
    for word in [
        "--out",
        "--router",
        "--robot",
        "--operator",
        "--not-after",
        "ca-key.pem",
    ] {
        assert!(out.contains(word), "--help does not mention {word}:\n{out}");
    }
    assert!(
        out.contains("NEVER"),
        "--help says the CA key stays where it was made"
    );

    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("x");
    let d = d.to_str().unwrap();
    for (args, says) in [
        (vec!["--out", d], "nothing to issue"),
        (vec!["--operator", "alice"], "--out OUT_DIR is required"),
        (
            vec!["--out", d, "--operator", "al ice"],
            "--operator: 'al ice'",
        ),
        (vec!["--out", d, "--operator", "a/b"], "--operator: 'a/b'"),
        (vec!["--out", d, "--robot", ""], "--robot: ''"),
        (vec!["--out", d, "--router", "-x"], "--router: '-x'"),
        (
            vec!["--out", d, "--operator", "alice", "--days", "soon"],
            "--days: 'soon'",
        ),
        (
            vec![
                "--out",
                d,
                "--operator",
                "alice",
                "--not-after",
                "not a date",
            ],
            "--not-after",
        ),
        (
            vec!["--out", d, "--robot-host", "x.local"],
            "--robot-host needs --robot",
        ),
        (
            vec!["--out", d, "--frobnicate"],
            "unknown option '--frobnicate'",
        ),
        (vec!["--out"], "--out needs a value"),
        (vec!["only-one-positional"], "expected ROUTER_HOST OUT_DIR"),
    ] {
        let (code, _, err) = run_make_certs(&args);
        assert_eq!(code, 2, "{args:?} must fail with exit code 2: {err}");
        assert!(err.contains(says), "{args:?}: expected `{says}` in:\n{err}");
    }
    assert!(
        !Path::new(d).join("master-alice.pem").exists(),
        "a refused run issued nothing"
    );
}
