//! Environment spec strings: `domain:key=value,key=value`.
//!
//! Every environment in orla is named by a spec string such as `column-balls:balls=4,columns=random`,
//! so that configs, the CLI, eval results on the wire and run directories all name an instance the
//! same way. Parsing is in two steps: [`EnvSpec::parse`] checks the syntax, the domain name and the
//! keys against the domain's declared parameters; each domain then reads typed values through
//! [`Params`], which names the domain, key and value in every error.

use std::collections::BTreeMap;
use std::fmt;

use crate::domain::Domain;

/// Why a spec string or one of its values was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// The text before `:` names no domain.
    #[error("unknown domain `{name}` in env spec `{spec}` (known: {known})")]
    UnknownDomain {
        /// The spec as given.
        spec: String,
        /// The unknown name.
        name: String,
        /// Comma-separated list of known domains.
        known: String,
    },
    /// A key that the domain does not declare.
    #[error("unknown key `{key}` for domain `{domain}` in env spec `{spec}` (known keys: {known})")]
    UnknownKey {
        /// The spec as given.
        spec: String,
        /// The domain.
        domain: &'static str,
        /// The unknown key.
        key: String,
        /// Comma-separated list of the domain's keys.
        known: String,
    },
    /// A value that does not parse or is out of range.
    #[error("bad value `{value}` for key `{key}` of domain `{domain}`: expected {expected}")]
    BadValue {
        /// The domain.
        domain: &'static str,
        /// The key.
        key: String,
        /// The value as given.
        value: String,
        /// What would have been accepted.
        expected: String,
    },
    /// The spec names an external environment whose server could not be started (see
    /// `orla_envs::external`).
    #[error("could not start external environment `{spec}`: {reason}")]
    Start {
        /// The spec as given.
        spec: String,
        /// Why, with the server's exit status and last stderr lines where known.
        reason: String,
    },
    /// The spec string is not `domain[:key=value,...]`.
    #[error("malformed env spec `{spec}`: {reason}")]
    Malformed {
        /// The spec as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// A parsed environment spec: a known domain and its `key=value` parameters (keys unique, sorted).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct EnvSpec {
    domain: Domain,
    params: BTreeMap<String, String>,
}

impl EnvSpec {
    /// Parse `domain[:key=value,...]`, checking the domain and that every key is one it declares.
    ///
    /// Only the first `:` separates the domain from its parameters, so a value may contain `:`
    /// (Navigation's `goal=3:7`). The external families (`gym`, `ocatari`, `hackatari`) take the
    /// environment's id first, without `id=` (`gym:ALE/Pong-v5,frameskip=4`); it is required.
    pub fn parse(text: &str) -> Result<Self, SpecError> {
        let malformed = |reason: &str| SpecError::Malformed {
            spec: text.to_string(),
            reason: reason.to_string(),
        };
        let text_trim = text.trim();
        if text_trim.is_empty() {
            return Err(malformed("empty spec"));
        }
        let (name, rest) = match text_trim.split_once(':') {
            Some((name, rest)) => (name.trim(), Some(rest)),
            None => (text_trim, None),
        };
        let domain = Domain::from_name(name).ok_or_else(|| SpecError::UnknownDomain {
            spec: text.to_string(),
            name: name.to_string(),
            known: Domain::ALL
                .iter()
                .chain(&Domain::EXTERNAL)
                .map(|d| d.name())
                .collect::<Vec<_>>()
                .join(", "),
        })?;
        let mut params = BTreeMap::new();
        if let Some(rest) = rest {
            for (i, pair) in rest.split(',').enumerate() {
                let pair = pair.trim();
                if pair.is_empty() {
                    return Err(malformed("empty `key=value` entry (stray comma?)"));
                }
                let (key, value) = match pair.split_once('=') {
                    Some(kv) => kv,
                    None if i == 0 && domain.is_external() => ("id", pair),
                    None => return Err(malformed(&format!("`{pair}` is not `key=value`"))),
                };
                let (key, value) = (key.trim(), value.trim());
                if key.is_empty() || value.is_empty() {
                    return Err(malformed(&format!("`{pair}` has an empty key or value")));
                }
                let info = domain.info();
                if !info.params.iter().any(|p| p.key == key) {
                    return Err(SpecError::UnknownKey {
                        spec: text.to_string(),
                        domain: info.name,
                        key: key.to_string(),
                        known: info.params.iter().map(|p| p.key).collect::<Vec<_>>().join(", "),
                    });
                }
                if params.insert(key.to_string(), value.to_string()).is_some() {
                    return Err(malformed(&format!("key `{key}` given twice")));
                }
            }
        }
        if domain.is_external() && !params.contains_key("id") {
            let example = if domain == Domain::Gym { "ALE/Pong-v5" } else { "Pong" };
            let name = domain.name();
            return Err(malformed(&format!(
                "`{name}` needs the environment's id first, e.g. `{name}:{example}`"
            )));
        }
        Ok(Self { domain, params })
    }

    /// The spec's domain.
    pub fn domain(&self) -> Domain {
        self.domain
    }

    /// The raw value of `key`, if given.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.params.get(key).map(String::as_str)
    }

    /// A copy with `key=value` set (replacing any earlier value); the key must be declared.
    pub fn with(&self, key: &str, value: &str) -> Result<Self, SpecError> {
        let mut params = self.params.clone();
        params.insert(key.to_string(), value.to_string());
        let text = Self {
            domain: self.domain,
            params,
        }
        .to_string();
        Self::parse(&text)
    }

    /// A reader of typed values, for the domain's constructor.
    pub fn params(&self) -> Params<'_> {
        Params { spec: self }
    }
}

impl fmt::Display for EnvSpec {
    /// The canonical form: the domain, then the given keys in sorted order.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.domain.name())?;
        let mut sep = ":";
        if let Some(id) = self.params.get("id").filter(|_| self.domain.is_external()) {
            write!(f, ":{id}")?;
            sep = ",";
        }
        for (k, v) in &self.params {
            if k == "id" && self.domain.is_external() {
                continue;
            }
            write!(f, "{sep}{k}={v}")?;
            sep = ",";
        }
        Ok(())
    }
}

impl std::str::FromStr for EnvSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

/// Typed access to a spec's values, with errors that name the domain, key and value.
pub struct Params<'a> {
    spec: &'a EnvSpec,
}

impl Params<'_> {
    fn bad(&self, key: &str, value: &str, expected: String) -> SpecError {
        SpecError::BadValue {
            domain: self.spec.domain.name(),
            key: key.to_string(),
            value: value.to_string(),
            expected,
        }
    }

    /// An integer in `lo..=hi`, or `default` when the key is absent.
    pub fn int(&self, key: &str, default: i64, lo: i64, hi: i64) -> Result<i64, SpecError> {
        let Some(raw) = self.spec.get(key) else {
            return Ok(default);
        };
        match raw.parse::<i64>() {
            Ok(v) if (lo..=hi).contains(&v) => Ok(v),
            _ => Err(self.bad(key, raw, format!("an integer in {lo}..={hi}"))),
        }
    }

    /// A finite number in `lo..=hi`, or `default` when the key is absent.
    pub fn float(&self, key: &str, default: f32, lo: f32, hi: f32) -> Result<f32, SpecError> {
        let Some(raw) = self.spec.get(key) else {
            return Ok(default);
        };
        match raw.parse::<f32>() {
            Ok(v) if v.is_finite() && (lo..=hi).contains(&v) => Ok(v),
            _ => Err(self.bad(key, raw, format!("a number in {lo}..={hi}"))),
        }
    }

    /// One of `choices`, or `default` when the key is absent. Returns the index into `choices`.
    pub fn choice(&self, key: &str, default: usize, choices: &[&str]) -> Result<usize, SpecError> {
        let Some(raw) = self.spec.get(key) else {
            return Ok(default);
        };
        choices
            .iter()
            .position(|c| *c == raw)
            .ok_or_else(|| self.bad(key, raw, format!("one of {}", choices.join(", "))))
    }

    /// The raw string value, for domain-specific formats (parse it with [`Params::reject`] on error).
    pub fn raw(&self, key: &str) -> Option<&str> {
        self.spec.get(key)
    }

    /// Build the error for a raw value that a domain could not parse.
    pub fn reject(&self, key: &str, expected: &str) -> SpecError {
        let value = self.spec.get(key).unwrap_or("");
        self.bad(key, value, expected.to_string())
    }

    /// The frame size from the common `width` and `height` keys (defaults: the domain's).
    pub fn frame_size(&self) -> Result<crate::FrameSize, SpecError> {
        let default = |key: &str| {
            let params = self.spec.domain.info().params;
            params
                .iter()
                .find(|p| p.key == key)
                .and_then(|p| p.default.parse().ok())
                .unwrap_or(48)
        };
        let width = self.int("width", default("width"), 16, 1024)?;
        let height = self.int("height", default("height"), 16, 1024)?;
        for (key, v) in [("width", width), ("height", height)] {
            if v % 16 != 0 {
                return Err(self.bad(key, &v.to_string(), "a multiple of 16 in 16..=1024".into()));
            }
        }
        Ok(crate::FrameSize {
            width: width as u32,
            height: height as u32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_form_sorts_keys_and_round_trips() {
        let s = EnvSpec::parse(" column-balls : columns=random , balls=4 ").unwrap();
        assert_eq!(s.to_string(), "column-balls:balls=4,columns=random");
        assert_eq!(EnvSpec::parse(&s.to_string()).unwrap(), s);
        assert_eq!(EnvSpec::parse("pizza").unwrap().to_string(), "pizza");
    }

    #[test]
    fn errors_name_the_problem() {
        let e = EnvSpec::parse("colum-balls:balls=4").unwrap_err();
        assert!(matches!(&e, SpecError::UnknownDomain { name, .. } if name == "colum-balls"));
        assert!(e.to_string().contains("column-balls"), "{e}");

        let e = EnvSpec::parse("column-balls:bals=4").unwrap_err();
        assert!(matches!(&e, SpecError::UnknownKey { key, .. } if key == "bals"), "{e}");
        assert!(e.to_string().contains("balls"), "lists the known keys: {e}");

        for bad in [
            "",
            "column-balls:",
            "column-balls:balls",
            "column-balls:balls=4,,x=1",
            "column-balls:=4",
        ] {
            assert!(matches!(EnvSpec::parse(bad), Err(SpecError::Malformed { .. })), "{bad}");
        }
        let e = EnvSpec::parse("column-balls:balls=1,balls=2").unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
    }

    #[test]
    fn typed_values_are_checked() {
        let s = EnvSpec::parse("column-balls:balls=x,width=40").unwrap();
        let p = s.params();
        let e = p.int("balls", 1, 1, 8).unwrap_err();
        assert!(
            matches!(&e, SpecError::BadValue { key, value, .. } if key == "balls" && value == "x"),
            "{e}"
        );
        let e = p.frame_size().unwrap_err();
        assert!(e.to_string().contains("multiple of 16"), "{e}");
        assert_eq!(p.int("max_steps", 7, 1, 9).unwrap(), 7, "absent keys take the default");
    }

    #[test]
    fn external_specs_take_their_id_first() {
        let s = EnvSpec::parse("gym:ALE/Pong-v5, frameskip=4").unwrap();
        assert_eq!(s.get("id"), Some("ALE/Pong-v5"));
        assert_eq!(s.to_string(), "gym:ALE/Pong-v5,frameskip=4");
        assert_eq!(EnvSpec::parse(&s.to_string()).unwrap(), s);
        let h = EnvSpec::parse("hackatari:Pong,modifs=lazy_enemy+up_drift,sticky=0").unwrap();
        assert_eq!(h.to_string(), "hackatari:Pong,modifs=lazy_enemy+up_drift,sticky=0");
        assert_eq!(
            EnvSpec::parse("gym:my_envs:Toy-v0").unwrap().get("id"),
            Some("my_envs:Toy-v0")
        );
        let size = EnvSpec::parse("ocatari:Pong").unwrap().params().frame_size().unwrap();
        assert_eq!((size.width, size.height), (96, 128), "the family's default size");

        let e = EnvSpec::parse("ocatari:frameskip=4").unwrap_err();
        assert!(e.to_string().contains("id first"), "{e}");
        let e = EnvSpec::parse("gym:ALE/Pong-v5,modifs=x").unwrap_err();
        assert!(
            matches!(e, SpecError::UnknownKey { .. }),
            "modifs is HackAtari's only: {e}"
        );
        let e = EnvSpec::parse("column-balls:4").unwrap_err();
        assert!(
            matches!(e, SpecError::Malformed { .. }),
            "built-in domains have no id: {e}"
        );
    }
}
