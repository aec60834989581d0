//! The `[record]` section of both programs' configuration files: where to record, and how
//! often to sample the statistics that are not events.
//!
//! Why here and not in each program: the master and the slave record the same way (a file
//! path, `--record FILE` overriding it, and a sampler thread beside the event channels), and
//! each used to carry its own copy of the section, its validation and its error, tied to
//! its own configuration module in a loop. The one difference, which statistics are sampled
//! and so the key and bounds of their period, is a [`StatsSampler`]: the master samples its
//! link ([`MasterLinkSampler`], `link_interval_s`, [`crate::messages::TOPIC_LINK`]), the slave
//! its counters ([`SlaveStatsSampler`], `stats_interval_s`,
//! [`crate::messages::TOPIC_SLAVE_STATS`]). Each program's file keeps its own key, and refuses
//! the other's as an unknown field.
//!
//! Errors name the dotted field (`record.path`, `record.link_interval_s`, …) as the
//! programs' own configuration errors do; they wrap [`RecordConfigError`].

use std::fmt;
use std::marker::PhantomData;
use std::path::PathBuf;
use std::time::Duration;

use serde::de::{self, MapAccess, Visitor};
use serde::ser::SerializeStruct;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// What a program samples periodically while it records: the key of the sample period in
/// `[record]` and its bounds.
pub trait StatsSampler {
    /// The key of the period in `[record]`, seconds.
    const INTERVAL_KEY: &'static str;
    /// The same, dotted, for errors (`record.` + [`Self::INTERVAL_KEY`]).
    const INTERVAL_FIELD: &'static str;
    /// Every key of `[record]` (`path` and [`Self::INTERVAL_KEY`]), for the unknown-field error.
    const FIELDS: &'static [&'static str];
    /// The period when the file does not give one, s.
    const DEFAULT_INTERVAL_S: f64;
    /// Shortest period allowed, s.
    const MIN_INTERVAL_S: f64;
    /// Longest period allowed, s.
    const MAX_INTERVAL_S: f64;
    /// The rule, as the error states it.
    const INTERVAL_RULE: &'static str;
}

/// The master's link statistics ([`crate::messages::LinkRecord`]): every 100 ms by default,
/// down to 1 ms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MasterLinkSampler;

impl StatsSampler for MasterLinkSampler {
    const INTERVAL_KEY: &'static str = "link_interval_s";
    const INTERVAL_FIELD: &'static str = "record.link_interval_s";
    const FIELDS: &'static [&'static str] = &["path", "link_interval_s"];
    const DEFAULT_INTERVAL_S: f64 = 0.1;
    const MIN_INTERVAL_S: f64 = 0.001;
    const MAX_INTERVAL_S: f64 = 60.0;
    const INTERVAL_RULE: &'static str = "must be in [0.001, 60] seconds";
}

/// The slave's counters ([`crate::messages::SlaveStatsRecord`]): every 500 ms by default,
/// down to 10 ms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SlaveStatsSampler;

impl StatsSampler for SlaveStatsSampler {
    const INTERVAL_KEY: &'static str = "stats_interval_s";
    const INTERVAL_FIELD: &'static str = "record.stats_interval_s";
    const FIELDS: &'static [&'static str] = &["path", "stats_interval_s"];
    const DEFAULT_INTERVAL_S: f64 = 0.5;
    const MIN_INTERVAL_S: f64 = 0.01;
    const MAX_INTERVAL_S: f64 = 60.0;
    const INTERVAL_RULE: &'static str = "must be in [0.01, 60] seconds";
}

/// `[record]` of a configuration file, as written (unknown keys refused).
///
/// Serde is written by hand only because the period's key depends on `S`; it behaves as the
/// derived `deny_unknown_fields, default` form would, and `path` is left out when absent.
#[derive(Debug, Clone, PartialEq)]
pub struct RawRecord<S> {
    /// Record the session to this MCAP file (`--record FILE` overrides it); none when absent.
    pub path: Option<PathBuf>,
    /// Period of the statistics samples, s, written as [`StatsSampler::INTERVAL_KEY`].
    pub stats_interval_s: f64,
    sampler: PhantomData<fn() -> S>,
}

impl<S: StatsSampler> Default for RawRecord<S> {
    fn default() -> Self {
        RawRecord {
            path: None,
            stats_interval_s: S::DEFAULT_INTERVAL_S,
            sampler: PhantomData,
        }
    }
}

/// `[record]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSettings {
    /// Record to this file (`--record FILE` overrides it).
    pub path: Option<PathBuf>,
    /// Period of the statistics samples (the master's link, the slave's counters).
    pub stats_interval: Duration,
}

/// A value of `[record]` out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config field `{field}` = {value} is invalid: {reason}")]
pub struct RecordConfigError {
    /// Dotted field (`record.path`, `record.link_interval_s`, …).
    pub field: &'static str,
    /// Value as written.
    pub value: String,
    /// Rule.
    pub reason: &'static str,
}

impl<S: StatsSampler> RawRecord<S> {
    /// Validates: a non-empty path, a period within the sampler's bounds.
    pub fn validate(&self) -> Result<RecordSettings, RecordConfigError> {
        if self.path.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err(RecordConfigError {
                field: "record.path",
                value: "\"\"".into(),
                reason: "must name a file (leave it out to record nothing)",
            });
        }
        let s = self.stats_interval_s;
        if !(s.is_finite() && (S::MIN_INTERVAL_S..=S::MAX_INTERVAL_S).contains(&s)) {
            return Err(RecordConfigError {
                field: S::INTERVAL_FIELD,
                value: s.to_string(),
                reason: S::INTERVAL_RULE,
            });
        }
        Ok(RecordSettings {
            path: self.path.clone(),
            stats_interval: Duration::from_secs_f64(s),
        })
    }
}

impl<S: StatsSampler> Serialize for RawRecord<S> {
    fn serialize<Ser: Serializer>(&self, serializer: Ser) -> Result<Ser::Ok, Ser::Error> {
        let mut st =
            serializer.serialize_struct("RawRecord", 1 + usize::from(self.path.is_some()))?;
        match &self.path {
            Some(p) => st.serialize_field("path", p)?,
            None => st.skip_field("path")?,
        }
        st.serialize_field(S::INTERVAL_KEY, &self.stats_interval_s)?;
        st.end()
    }
}

impl<'de, S: StatsSampler> Deserialize<'de> for RawRecord<S> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct RawRecordVisitor<S>(PhantomData<fn() -> S>);

        impl<'de, S: StatsSampler> Visitor<'de> for RawRecordVisitor<S> {
            type Value = RawRecord<S>;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("the [record] table")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RawRecord<S>, A::Error> {
                let mut raw = RawRecord::<S>::default();
                let (mut seen_path, mut seen_interval) = (false, false);
                while let Some(key) = map.next_key::<String>()? {
                    if key == "path" {
                        if std::mem::replace(&mut seen_path, true) {
                            return Err(de::Error::duplicate_field("path"));
                        }
                        raw.path = map.next_value()?;
                    } else if key == S::INTERVAL_KEY {
                        if std::mem::replace(&mut seen_interval, true) {
                            return Err(de::Error::duplicate_field(S::INTERVAL_KEY));
                        }
                        raw.stats_interval_s = map.next_value()?;
                    } else {
                        return Err(de::Error::unknown_field(&key, S::FIELDS));
                    }
                }
                Ok(raw)
            }
        }

        deserializer.deserialize_struct("RawRecord", S::FIELDS, RawRecordVisitor(PhantomData))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse<S: StatsSampler>(json: &str) -> Result<RawRecord<S>, String> {
        serde_json::from_str(json).map_err(|e| e.to_string())
    }

    #[test]
    fn the_keys_agree() {
        fn check<S: StatsSampler>() {
            assert_eq!(S::FIELDS, &["path", S::INTERVAL_KEY]);
            assert_eq!(S::INTERVAL_FIELD, format!("record.{}", S::INTERVAL_KEY));
            assert!(S::INTERVAL_RULE.contains(&S::MIN_INTERVAL_S.to_string()));
            let d = RawRecord::<S>::default().validate().unwrap();
            assert_eq!(d.stats_interval.as_secs_f64(), S::DEFAULT_INTERVAL_S);
        }
        check::<MasterLinkSampler>();
        check::<SlaveStatsSampler>();
    }

    #[test]
    fn each_program_takes_its_own_key_and_refuses_the_others() {
        let m = parse::<MasterLinkSampler>(r#"{"path": "m.mcap", "link_interval_s": 0.25}"#)
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(m.path, Some(PathBuf::from("m.mcap")));
        assert_eq!(m.stats_interval, Duration::from_millis(250));
        let e = parse::<MasterLinkSampler>(r#"{"stats_interval_s": 1}"#).unwrap_err();
        assert!(
            e.contains("stats_interval_s") && e.contains("link_interval_s"),
            "{e}"
        );
        let s = parse::<SlaveStatsSampler>(r#"{"stats_interval_s": 2}"#).unwrap();
        assert_eq!(s.path, None);
        assert_eq!(s.validate().unwrap().stats_interval, Duration::from_secs(2));
        assert!(parse::<SlaveStatsSampler>(r#"{"link_interval_s": 1}"#).is_err());
        assert!(parse::<SlaveStatsSampler>(r#"{"file": "x"}"#).is_err());
    }

    #[test]
    fn errors_name_the_field() {
        let e = parse::<MasterLinkSampler>(r#"{"link_interval_s": 0}"#)
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(e.field, "record.link_interval_s");
        assert!(e.to_string().contains("record.link_interval_s"), "{e}");
        let e = parse::<SlaveStatsSampler>(r#"{"stats_interval_s": 0.001}"#)
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(e.field, "record.stats_interval_s");
        let e = parse::<SlaveStatsSampler>(r#"{"path": ""}"#)
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(e.field, "record.path");
    }

    #[test]
    fn it_serialises_as_written() {
        let d = RawRecord::<SlaveStatsSampler>::default();
        assert_eq!(
            serde_json::to_string(&d).unwrap(),
            r#"{"stats_interval_s":0.5}"#
        );
        let with_path = RawRecord::<MasterLinkSampler> {
            path: Some("a.mcap".into()),
            ..RawRecord::default()
        };
        let text = serde_json::to_string(&with_path).unwrap();
        assert_eq!(text, r#"{"path":"a.mcap","link_interval_s":0.1}"#);
        assert_eq!(parse::<MasterLinkSampler>(&text).unwrap(), with_path);
    }
}
