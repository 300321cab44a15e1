//! The secure profile: one directory of keys turns on, for every role, TLS with mutual
//! certificates, user/password authentication and (on routers) access control by role.
//!
//! `orla keys init DIR` ([`init`]) writes a private CA, one certificate and key per role kind
//! ([`RoleKind`]: the certificate's common name is `orla-<kind>`), one password per kind and the
//! routers' user dictionary. With `--actors N` the training actors get one identity each instead
//! of a shared one (`actor-<id>`, common name `orla-actor-<id>`), and the routers let each put
//! experience, metrics and its liveliness token only under its own id. `--secure DIR` then makes a role's session ([`SecureProfile::apply`])
//! connect over `tls/` or `quic/` only ([`SecureLink`]), prove its kind twice (certificate and password), and, on a router,
//! deny by default and allow each kind only the messages its role sends and receives
//! ([`access_control`]; deploy/README.md lists the rules beside their JSON5).

use std::path::{Path, PathBuf};

use crate::{Result, TransportError};

/// The kinds of participant a run has; each has its own certificate, password and rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RoleKind {
    /// A Zenoh router (also what routers present to each other).
    Router,
    /// The learner: the run's authority on weights and credit.
    Learner,
    /// A training actor.
    Actor,
    /// The eval actor.
    Eval,
    /// An extractor service replica.
    Extractor,
    /// A read-only observer of metrics and membership.
    Watcher,
}

impl RoleKind {
    /// Every kind.
    pub const ALL: [RoleKind; 6] = [
        RoleKind::Router,
        RoleKind::Learner,
        RoleKind::Actor,
        RoleKind::Eval,
        RoleKind::Extractor,
        RoleKind::Watcher,
    ];

    /// The kind's name: its user name and the stem of its files.
    pub fn name(self) -> &'static str {
        match self {
            RoleKind::Router => "router",
            RoleKind::Learner => "learner",
            RoleKind::Actor => "actor",
            RoleKind::Eval => "eval",
            RoleKind::Extractor => "extractor",
            RoleKind::Watcher => "watcher",
        }
    }

    /// The common name of the kind's certificate.
    pub fn common_name(self) -> String {
        format!("orla-{}", self.name())
    }
}

/// The files of a keys directory.
#[derive(Debug, Clone)]
pub struct KeysDir {
    dir: PathBuf,
}

impl KeysDir {
    /// The keys directory `dir` (nothing is read yet).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The CA certificate every role verifies its peers with.
    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    /// An identity's certificate (`identity`: a kind's name, or `actor-<id>`).
    pub fn certificate(&self, identity: &str) -> PathBuf {
        self.dir.join(format!("{identity}.pem"))
    }

    /// An identity's private key.
    pub fn key(&self, identity: &str) -> PathBuf {
        self.dir.join(format!("{identity}.key"))
    }

    /// An identity's password.
    pub fn password(&self, identity: &str) -> PathBuf {
        self.dir.join(format!("{identity}.password"))
    }

    /// The routers' `user:password` dictionary.
    pub fn users(&self) -> PathBuf {
        self.dir.join("users.txt")
    }

    /// The files a session of `identity` needs (a router's also the user dictionary).
    fn needed_by(&self, identity: &str) -> Vec<PathBuf> {
        let mut files = vec![
            self.ca(),
            self.certificate(identity),
            self.key(identity),
            self.password(identity),
        ];
        if identity == RoleKind::Router.name() {
            files.push(self.users());
        }
        files
    }

    /// The actor ids that have their own identity (keys made with `--actors`), from the routers'
    /// user dictionary, ascending.
    pub fn own_actor_ids(&self) -> Result<Vec<u32>> {
        let path = self.users();
        let users = std::fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
        let mut ids: Vec<u32> = users
            .lines()
            .filter_map(|l| l.split_once(':'))
            .filter_map(|(user, _)| user.strip_prefix("actor-"))
            .filter_map(|id| id.parse().ok())
            .collect();
        ids.sort_unstable();
        Ok(ids)
    }
}

/// The identity name of actor `id` when it has its own keys.
fn own_actor(id: u32) -> String {
    format!("actor-{id}")
}

fn io_error(path: &Path, e: std::io::Error) -> TransportError {
    TransportError::Config(format!("{}: {e}", path.display()))
}

fn keygen_error(e: rcgen::Error) -> TransportError {
    TransportError::Config(format!("generating keys: {e}"))
}

/// Random bytes from the operating system, as hex.
fn random_hex(bytes: usize) -> Result<String> {
    use ring::rand::SecureRandom;
    let mut buf = vec![0u8; bytes];
    ring::rand::SystemRandom::new()
        .fill(&mut buf)
        .map_err(|_| TransportError::Config("the operating system gave no random bytes".into()))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// Write `contents` to `path`, readable by its owner only (keys and passwords).
fn write_private(path: &Path, contents: &str) -> Result<()> {
    use std::io::Write;
    #[cfg(unix)]
    use std::os::unix::fs::OpenOptionsExt;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    options.mode(0o600);
    let mut f = options.open(path).map_err(|e| io_error(path, e))?;
    f.write_all(contents.as_bytes()).map_err(|e| io_error(path, e))
}

/// Create a keys directory: a CA, a certificate, key and password per [`RoleKind`], and the
/// routers' user dictionary. The router's certificate names `router_hosts` (the names and
/// addresses clients connect to; `localhost` and `127.0.0.1` are always included). With
/// `own_actors` = Some(N), actors 0..N get one identity each (`actor-<id>`) and there is no
/// shared actor identity. Refuses a directory that already holds a CA, so keys are never
/// overwritten by accident. Returns the files written.
pub fn init(dir: &Path, router_hosts: &[String], own_actors: Option<u32>) -> Result<Vec<PathBuf>> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
    };
    let keys = KeysDir::new(dir);
    if keys.ca().exists() {
        return Err(TransportError::Config(format!(
            "{} already holds keys ({} exists): remove the directory to make new ones",
            dir.display(),
            keys.ca().display()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;

    let mut ca_params = CertificateParams::new(Vec::<String>::new()).map_err(keygen_error)?;
    ca_params.distinguished_name.push(DnType::CommonName, "orla-ca");
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_key = KeyPair::generate().map_err(keygen_error)?;
    let ca_cert = ca_params.self_signed(&ca_key).map_err(keygen_error)?;
    let issuer = Issuer::new(ca_params, ca_key);
    let mut written = vec![keys.ca()];
    std::fs::write(keys.ca(), ca_cert.pem()).map_err(|e| io_error(&keys.ca(), e))?;

    if own_actors == Some(0) {
        return Err(TransportError::Config(
            "--actors 0: give at least one actor its own identity, or leave --actors out for a shared one".into(),
        ));
    }
    let mut identities: Vec<(RoleKind, String)> = Vec::new();
    for kind in RoleKind::ALL {
        match (kind, own_actors) {
            (RoleKind::Actor, Some(n)) => identities.extend((0..n).map(|id| (kind, own_actor(id)))),
            _ => identities.push((kind, kind.name().to_string())),
        }
    }
    let mut users = String::new();
    for (kind, identity) in &identities {
        let kind = *kind;
        // Every kind's certificate names the local host, so that any role may also serve TLS
        // locally; the router's also names the hosts clients reach it by.
        let mut names = vec!["localhost".to_string(), "127.0.0.1".to_string()];
        if kind == RoleKind::Router {
            names.extend(
                router_hosts
                    .iter()
                    .filter(|h| !names.contains(h))
                    .cloned()
                    .collect::<Vec<_>>(),
            );
        }
        let mut params = CertificateParams::new(names).map_err(keygen_error)?;
        params
            .distinguished_name
            .push(DnType::CommonName, format!("orla-{identity}"));
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().map_err(keygen_error)?;
        let cert = params.signed_by(&key, &issuer).map_err(keygen_error)?;
        let cert_path = keys.certificate(identity);
        std::fs::write(&cert_path, cert.pem()).map_err(|e| io_error(&cert_path, e))?;
        write_private(&keys.key(identity), &key.serialize_pem())?;
        let password = random_hex(24)?;
        write_private(&keys.password(identity), &password)?;
        users.push_str(&format!("{identity}:{password}\n"));
        written.extend([cert_path, keys.key(identity), keys.password(identity)]);
    }
    write_private(&keys.users(), &users)?;
    written.push(keys.users());
    Ok(written)
}

/// A role's use of a keys directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SecureProfile {
    /// The keys directory.
    pub dir: PathBuf,
    /// Which kind this session proves it is.
    pub kind: RoleKind,
    /// For a training actor, its id: with keys made by `--actors`, the actor proves it is this
    /// actor (`actor-<id>`), not any actor.
    pub actor_id: Option<u32>,
}

impl SecureProfile {
    /// The profile of a session of `kind` that is no particular actor.
    pub fn new(dir: impl Into<PathBuf>, kind: RoleKind) -> Self {
        Self {
            dir: dir.into(),
            kind,
            actor_id: None,
        }
    }

    /// The name of the identity this session proves: its kind's, or `actor-<id>` where the keys
    /// give the actor its own. An actor whose keys have per-actor identities but none for its id
    /// is refused, with the ids there are.
    pub fn identity(&self) -> Result<String> {
        let keys = KeysDir::new(&self.dir);
        match (self.kind, self.actor_id) {
            (RoleKind::Actor, Some(id)) => {
                let own = own_actor(id);
                if keys.certificate(&own).is_file() {
                    return Ok(own);
                }
                // Shared actor keys, or no keys at all (`apply` names the missing files).
                let ids = keys.own_actor_ids().unwrap_or_default();
                if ids.is_empty() || keys.certificate(RoleKind::Actor.name()).is_file() {
                    return Ok(RoleKind::Actor.name().to_string());
                }
                Err(TransportError::Config(format!(
                    "--secure {}: no identity for actor {id} ({} is missing): these keys give actors {}..={} their own; make keys that cover every actor id (`orla keys init DIR --actors N`)",
                    self.dir.display(),
                    keys.certificate(&own).display(),
                    ids[0],
                    ids[ids.len() - 1],
                )))
            }
            (kind, _) => Ok(kind.name().to_string()),
        }
    }

    /// Turn the profile on in `c`: TLS with this kind's certificate and mutual authentication,
    /// this kind's user and password and, for a router, the listening certificate, the user
    /// dictionary and [`access_control`]. Every file is checked first, and a missing one named.
    pub fn apply(&self, c: &mut zenoh::Config) -> Result<()> {
        let keys = KeysDir::new(&self.dir);
        let identity = self.identity()?;
        for f in keys.needed_by(&identity) {
            if !f.is_file() {
                return Err(TransportError::Config(format!(
                    "--secure {}: {} is missing (make the directory with `orla keys init {}`)",
                    self.dir.display(),
                    f.display(),
                    self.dir.display()
                )));
            }
        }
        let path = |p: PathBuf| serde_json::Value::String(p.display().to_string()).to_string();
        let password_file = keys.password(&identity);
        let password = std::fs::read_to_string(&password_file).map_err(|e| io_error(&password_file, e))?;
        let mut settings = vec![
            ("transport/link/tls/root_ca_certificate", path(keys.ca())),
            ("transport/link/tls/enable_mtls", "true".to_string()),
            (
                "transport/link/tls/connect_certificate",
                path(keys.certificate(&identity)),
            ),
            ("transport/link/tls/connect_private_key", path(keys.key(&identity))),
            (
                "transport/auth/usrpwd/user",
                serde_json::Value::from(identity.as_str()).to_string(),
            ),
            (
                "transport/auth/usrpwd/password",
                serde_json::Value::from(password.trim()).to_string(),
            ),
        ];
        if self.kind == RoleKind::Router {
            settings.extend([
                (
                    "transport/link/tls/listen_certificate",
                    path(keys.certificate(&identity)),
                ),
                ("transport/link/tls/listen_private_key", path(keys.key(&identity))),
                ("transport/auth/usrpwd/dictionary_file", path(keys.users())),
                ("access_control", access_control(&keys.own_actor_ids()?).to_string()),
            ]);
        }
        for (key, value) in settings {
            c.insert_json5(key, &value)
                .map_err(|e| TransportError::Config(format!("--secure: {key}: {e}")))?;
        }
        Ok(())
    }
}

/// The link a secure session runs over. Both take the profile's certificates
/// (`transport/link/tls/...`) and identify a participant by its certificate's common name, and
/// each fails in its own way inside Zenoh 1.10 (deploy/README.md, measured): TLS over TCP, the
/// default, shares one rustls connection between its reader and writer tasks, unsoundly
/// (eclipse-zenoh/zenoh#2557), and under the extractor's traffic across three hosts it aborted
/// the process holding it; QUIC (TLS 1.3 over UDP) keeps send and receive streams apart and
/// carried those three hosts, but a client whose local router was killed under heavy traffic
/// never rejoined its restart, where TCP's reset lets TLS rejoin in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SecureLink {
    /// `tls/HOST:PORT`.
    #[default]
    Tls,
    /// `quic/HOST:PORT`.
    Quic,
}

impl SecureLink {
    /// Every link, in the order the error messages name them.
    pub const ALL: [SecureLink; 2] = [SecureLink::Tls, SecureLink::Quic];

    /// The endpoint scheme (`quic`, `tls`).
    pub fn scheme(self) -> &'static str {
        match self {
            SecureLink::Quic => "quic",
            SecureLink::Tls => "tls",
        }
    }

    /// `SCHEME/HOST:PORT`.
    pub fn endpoint(self, host: &str, port: u16) -> String {
        format!("{}/{host}:{port}", self.scheme())
    }
}

impl std::str::FromStr for SecureLink {
    type Err = TransportError;

    fn from_str(s: &str) -> Result<Self> {
        SecureLink::ALL
            .into_iter()
            .find(|l| l.scheme() == s)
            .ok_or_else(|| TransportError::Config(format!("secure link `{s}`: expected tls or quic")))
    }
}

/// Every endpoint of a secure session must be TLS or QUIC: an error naming the first that is not.
pub fn check_endpoints(endpoints: &[String]) -> Result<()> {
    let secure = |e: &String| {
        SecureLink::ALL
            .iter()
            .any(|l| e.strip_prefix(l.scheme()).is_some_and(|rest| rest.starts_with('/')))
    };
    match endpoints.iter().find(|e| !secure(e)) {
        Some(e) => Err(TransportError::Config(format!(
            "--secure talks TLS only: endpoint `{e}` must be `tls/HOST:PORT` or `quic/HOST:PORT`"
        ))),
        None => Ok(()),
    }
}

/// One access-control rule: `messages` on `key_exprs` in `flows` (`ingress`: from the client to
/// the router; `egress`: from the router to it). A declaration is allowed only where a rule's key
/// expression includes the declared one, so a publisher's `*-matching` rule (the subscribers'
/// declarations reaching it, without which its puts go nowhere) names the subscribers' own
/// expressions (`orla/*/eval/**`, not `orla/*/eval/*`).
fn rule(id: &str, messages: &[&str], flows: &[&str], key_exprs: &[&str]) -> serde_json::Value {
    serde_json::json!({"id": id, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs})
}

/// The routers' access control: deny by default; each kind (identified by its certificate's
/// common name and its user name together) may send and receive only what its role does. Each
/// actor of `own_actor_ids` (keys made with `--actors`) is a subject of its own, whose experience,
/// metrics and liveliness token are allowed only under its id; the shared actor subject is then
/// left out (no one holds its keys).
pub fn access_control(own_actor_ids: &[u32]) -> serde_json::Value {
    const IN: &[&str] = &["ingress"];
    const OUT: &[&str] = &["egress"];
    const BOTH: &[&str] = &["ingress", "egress"];
    // Membership: every role declares its token and may watch everyone's.
    let membership = |id: &str, own: &'static str| {
        vec![
            rule(&format!("{id}-token"), &["liveliness_token"], IN, &[own]),
            rule(
                &format!("{id}-membership"),
                &["declare_liveliness_subscriber", "liveliness_query"],
                IN,
                &["orla/*/alive/**"],
            ),
            rule(
                &format!("{id}-membership-in"),
                &["liveliness_token", "reply"],
                OUT,
                &["orla/*/alive/**"],
            ),
        ]
    };
    let mut rules = vec![
        // Routers relay everything to each other.
        rule(
            "router-all",
            &[
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "reply",
                "declare_queryable",
                "liveliness_token",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            BOTH,
            &["orla/**"],
        ),
        // The learner: weights and credit out, the weights queryable, experience and evals in.
        rule(
            "learner-publish",
            &["put"],
            IN,
            &["orla/*/weights", "orla/*/credit", "orla/*/metrics/learner/*"],
        ),
        rule(
            "learner-publish-matching",
            &["declare_subscriber"],
            OUT,
            &["orla/*/weights", "orla/*/credit", "orla/*/metrics/**"],
        ),
        rule(
            "learner-weights-latest",
            &["declare_queryable", "reply"],
            IN,
            &["orla/*/weights/latest"],
        ),
        rule(
            "learner-weights-latest-query",
            &["query"],
            OUT,
            &["orla/*/weights/latest"],
        ),
        rule(
            "learner-receive",
            &["declare_subscriber"],
            IN,
            &["orla/*/experience/**", "orla/*/eval/**"],
        ),
        rule(
            "learner-receive-in",
            &["put"],
            OUT,
            &["orla/*/experience/**", "orla/*/eval/**"],
        ),
        // Training actors: experience out; weights, credit and detections in.
        rule(
            "actor-publish",
            &["put"],
            IN,
            &["orla/*/experience/**", "orla/*/metrics/actor/*"],
        ),
        rule(
            "actor-publish-matching",
            &["declare_subscriber"],
            OUT,
            &["orla/*/experience/**", "orla/*/metrics/**"],
        ),
        rule(
            "actor-follow",
            &["declare_subscriber"],
            IN,
            &["orla/*/weights", "orla/*/credit"],
        ),
        rule("actor-follow-in", &["put"], OUT, &["orla/*/weights", "orla/*/credit"]),
        rule(
            "actor-query",
            &["query"],
            IN,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        rule(
            "actor-query-in",
            &["reply"],
            OUT,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        rule(
            "actor-query-matching",
            &["declare_queryable"],
            OUT,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        // The eval actor: eval results out; weights in.
        rule(
            "eval-publish",
            &["put"],
            IN,
            &["orla/*/eval/*", "orla/*/metrics/eval/*"],
        ),
        rule(
            "eval-publish-matching",
            &["declare_subscriber"],
            OUT,
            &["orla/*/eval/**", "orla/*/metrics/**"],
        ),
        rule(
            "eval-follow",
            &["declare_subscriber"],
            IN,
            &["orla/*/weights", "orla/*/credit"],
        ),
        rule("eval-follow-in", &["put"], OUT, &["orla/*/weights", "orla/*/credit"]),
        rule(
            "eval-query",
            &["query"],
            IN,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        rule(
            "eval-query-in",
            &["reply"],
            OUT,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        rule(
            "eval-query-matching",
            &["declare_queryable"],
            OUT,
            &["orla/*/weights/latest", "orla/*/extractor/detect"],
        ),
        // An extractor replica: answers detection queries.
        rule(
            "extractor-serve",
            &["declare_queryable", "reply"],
            IN,
            &["orla/*/extractor/detect"],
        ),
        rule("extractor-serve-in", &["query"], OUT, &["orla/*/extractor/detect"]),
        rule("extractor-publish", &["put"], IN, &["orla/*/metrics/extractor/*"]),
        rule(
            "extractor-publish-matching",
            &["declare_subscriber"],
            OUT,
            &["orla/*/metrics/**"],
        ),
        // A watcher: metrics and membership, read only.
        rule("watcher-read", &["declare_subscriber"], IN, &["orla/*/metrics/**"]),
        rule("watcher-read-in", &["put"], OUT, &["orla/*/metrics/**"]),
    ];
    for (kind, own) in [
        ("learner", "orla/*/alive/learner/*"),
        ("actor", "orla/*/alive/actor/*"),
        ("eval", "orla/*/alive/eval/*"),
        ("extractor", "orla/*/alive/extractor/*"),
    ] {
        rules.extend(membership(kind, own));
    }
    rules.push(rule(
        "watcher-membership",
        &["declare_liveliness_subscriber", "liveliness_query"],
        IN,
        &["orla/*/alive/**"],
    ));
    rules.push(rule(
        "watcher-membership-in",
        &["liveliness_token", "reply"],
        OUT,
        &["orla/*/alive/**"],
    ));
    let ids = |prefix: &str| -> Vec<String> {
        rules
            .iter()
            .filter_map(|r| r["id"].as_str())
            .filter(|id| id.starts_with(&format!("{prefix}-")))
            .map(str::to_string)
            .collect()
    };
    // A client proves its kind twice: certificate and password. Between two routers only the one
    // that connects sends a password, so the accepted side's peer has none on the connecting
    // router's end: routers are known by their certificate alone (mutual TLS with the run's CA).
    let mut subjects: Vec<serde_json::Value> = Vec::new();
    let mut policies: Vec<serde_json::Value> = Vec::new();
    for k in RoleKind::ALL {
        if k == RoleKind::Actor && !own_actor_ids.is_empty() {
            continue;
        }
        subjects.push(match k {
            RoleKind::Router => serde_json::json!({"id": k.name(), "cert_common_names": [k.common_name()]}),
            _ => serde_json::json!({
                "id": k.name(),
                "cert_common_names": [k.common_name()],
                "usernames": [k.name()],
            }),
        });
        policies.push(serde_json::json!({"id": k.name(), "rules": ids(k.name()), "subjects": [k.name()]}));
    }
    // What every actor may do whoever it is; what it sends under its id is its own rules'.
    const OWN: [&str; 2] = ["actor-publish", "actor-token"];
    let shared: Vec<String> = ids("actor")
        .into_iter()
        .filter(|id| !OWN.contains(&id.as_str()))
        .collect();
    for &id in own_actor_ids {
        let who = own_actor(id);
        rules.push(rule(
            &format!("{who}-publish"),
            &["put"],
            IN,
            &[
                &format!("orla/*/experience/*/{id}"),
                &format!("orla/*/metrics/actor/{id}"),
            ],
        ));
        rules.push(rule(
            &format!("{who}-token"),
            &["liveliness_token"],
            IN,
            &[&format!("orla/*/alive/actor/{id}")],
        ));
        subjects.push(serde_json::json!({
            "id": who,
            "cert_common_names": [format!("orla-{who}")],
            "usernames": [who],
        }));
        let mut own_rules = shared.clone();
        own_rules.extend([format!("{who}-publish"), format!("{who}-token")]);
        policies.push(serde_json::json!({"id": who, "rules": own_rules, "subjects": [who]}));
    }
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_has_rules_and_the_config_accepts_them() {
        for own in [vec![], vec![0, 1, 7]] {
            let acl = access_control(&own);
            let rule_ids: Vec<&str> = acl["rules"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["id"].as_str().unwrap())
                .collect();
            for p in acl["policies"].as_array().unwrap() {
                let rules = p["rules"].as_array().unwrap();
                assert!(!rules.is_empty(), "{p}");
                for r in rules {
                    assert!(rule_ids.contains(&r.as_str().unwrap()), "{p} names an unknown rule {r}");
                }
            }
            let policy = |id: &str| {
                acl["policies"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|p| p["id"] == id)
                    .cloned()
            };
            assert_eq!(policy("actor").is_some(), own.is_empty());
            if let Some(p) = policy("actor-7") {
                let rules: Vec<&str> = p["rules"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|r| r.as_str().unwrap())
                    .collect();
                assert!(
                    rules.contains(&"actor-7-publish") && rules.contains(&"actor-follow"),
                    "{p}"
                );
                assert!(
                    !rules.contains(&"actor-publish") && !rules.contains(&"actor-1-publish"),
                    "{p}"
                );
            }
            let mut c = zenoh::Config::default();
            c.insert_json5("access_control", &acl.to_string()).unwrap();
        }
    }

    #[test]
    fn init_writes_every_file_once_and_refuses_to_overwrite() {
        let dir = std::env::temp_dir().join(format!("orla-keys-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let files = init(&dir, &["node1".into()], None).unwrap();
        assert_eq!(files.len(), 2 + 3 * RoleKind::ALL.len());
        let keys = KeysDir::new(&dir);
        for kind in RoleKind::ALL {
            for f in keys.needed_by(kind.name()) {
                assert!(f.is_file(), "{}", f.display());
            }
        }
        let users = std::fs::read_to_string(keys.users()).unwrap();
        assert_eq!(users.lines().count(), RoleKind::ALL.len());
        let e = init(&dir, &[], None).unwrap_err().to_string();
        assert!(e.contains("already holds keys"), "{e}");
        let mut c = zenoh::Config::default();
        SecureProfile::new(&dir, RoleKind::Router).apply(&mut c).unwrap();
        assert_eq!(c.get_json("transport/link/tls/enable_mtls").unwrap(), "true");
        std::fs::remove_dir_all(&dir).unwrap();
        let e = SecureProfile::new(&dir, RoleKind::Actor)
            .apply(&mut c)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ca.pem is missing"), "{e}");
    }

    #[test]
    fn per_actor_keys_give_each_actor_its_own_identity_and_refuse_an_id_they_do_not_cover() {
        let dir = std::env::temp_dir().join(format!("orla-keys-own-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let files = init(&dir, &[], Some(3)).unwrap();
        assert_eq!(files.len(), 2 + 3 * (RoleKind::ALL.len() - 1 + 3));
        let keys = KeysDir::new(&dir);
        assert_eq!(keys.own_actor_ids().unwrap(), vec![0, 1, 2]);
        assert!(!keys.certificate("actor").exists());
        let actor = |id| SecureProfile {
            actor_id: id,
            ..SecureProfile::new(&dir, RoleKind::Actor)
        };
        assert_eq!(actor(Some(2)).identity().unwrap(), "actor-2");
        let mut c = zenoh::Config::default();
        actor(Some(1)).apply(&mut c).unwrap();
        assert_eq!(c.get_json("transport/auth/usrpwd/user").unwrap(), "\"actor-1\"");
        let e = actor(Some(3)).apply(&mut c).unwrap_err().to_string();
        assert!(
            e.contains("no identity for actor 3") && e.contains("actors 0..=2"),
            "{e}"
        );
        let e = actor(None).apply(&mut c).unwrap_err().to_string();
        assert!(e.contains("actor.pem is missing"), "{e}");
        let e = init(&dir.join("none"), &[], Some(0)).unwrap_err().to_string();
        assert!(e.contains("--actors 0"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn secure_endpoints_are_tls_or_quic_and_nothing_else() {
        let ok = ["quic/10.0.0.1:7447".to_string(), "tls/localhost:7447".to_string()];
        check_endpoints(&ok).unwrap();
        for bad in ["tcp/127.0.0.1:7447", "quicx/h:1", "tlsfoo/h:1", "udp/h:1"] {
            let e = check_endpoints(&[ok[0].clone(), bad.to_string()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
        assert_eq!("quic".parse::<SecureLink>().unwrap(), SecureLink::Quic);
        assert_eq!(SecureLink::Tls.endpoint("localhost", 7447), "tls/localhost:7447");
        assert_eq!(SecureLink::default(), SecureLink::Tls);
        let e = "tcp".parse::<SecureLink>().unwrap_err().to_string();
        assert!(e.contains("`tcp`") && e.contains("tls or quic"), "{e}");
    }
}
