//! Builder parameters: plain structs whose `Default` holds the authors' values, parsed from
//! `key=value` pairs laid over those defaults, range-checked, and serialised into every result.

use serde::{de::DeserializeOwned, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// A parameter name the builder does not have.
    #[error("builder {builder}: unknown parameter '{name}' (known: {known})")]
    UnknownParam { builder: String, name: String, known: String },
    /// A value that does not parse or is out of range.
    #[error("builder {builder}: parameter '{name}' = {value}: {reason}")]
    InvalidParam { builder: String, name: String, value: String, reason: String },
    #[error("unknown builder '{0}' (see `bvhq builders`)")]
    UnknownBuilder(String),
    #[error("{0}")]
    Input(#[from] bvhq_core::InputError),
    #[error("{0}")]
    Other(String),
}

/// A builder's parameter struct.
pub trait Params: Default + Clone + Serialize + DeserializeOwned + Send + Sync + 'static {
    /// Range checks; name the parameter and its range in the error
    /// (use [`invalid`] to make one).
    fn check(&self, builder: &str) -> Result<(), BuildError>;
}

/// Makes the error for a parameter out of range.
pub fn invalid(builder: &str, name: &str, value: impl std::fmt::Display, reason: impl Into<String>) -> BuildError {
    BuildError::InvalidParam {
        builder: builder.into(),
        name: name.into(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// Lays `key=value` pairs over `P::default()`: values are read as JSON (numbers, booleans,
/// `null`, `inf`) and else as strings; unknown keys and type mismatches are errors naming the
/// parameter. Then runs `P::check`.
pub fn parse_params<P: Params>(builder: &str, kv: &[(String, String)]) -> Result<P, BuildError> {
    let mut json = serde_json::to_value(P::default()).expect("params serialise");
    let obj = json.as_object_mut().expect("params are a struct");
    for (k, v) in kv {
        if !obj.contains_key(k) {
            let known: Vec<&str> = obj.keys().map(|s| s.as_str()).collect();
            return Err(BuildError::UnknownParam { builder: builder.into(), name: k.clone(), known: known.join(", ") });
        }
        let value = match v.trim() {
            "inf" | "+inf" | "infinity" => serde_json::json!(f64::MAX),
            t => serde_json::from_str(t).unwrap_or_else(|_| serde_json::Value::String(t.to_string())),
        };
        obj.insert(k.clone(), value);
    }
    let p: P = serde_json::from_value(json.clone()).map_err(|e| {
        let name = kv.iter().map(|(k, _)| k.as_str()).collect::<Vec<_>>().join(", ");
        BuildError::InvalidParam { builder: builder.into(), name, value: json.to_string(), reason: e.to_string() }
    })?;
    p.check(builder)?;
    Ok(p)
}

/// Splits `k=v` strings from the command line.
pub fn split_kv(items: &[String]) -> Result<Vec<(String, String)>, BuildError> {
    items
        .iter()
        .map(|s| match s.split_once('=') {
            Some((k, v)) => Ok((k.trim().to_string(), v.trim().to_string())),
            None => Err(BuildError::Other(format!("parameter '{s}' is not of the form key=value"))),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Clone, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct P {
        bins: u32,
        alpha: f64,
    }
    impl Default for P {
        fn default() -> Self {
            P { bins: 8, alpha: 1e-5 }
        }
    }
    impl Params for P {
        fn check(&self, b: &str) -> Result<(), BuildError> {
            if self.bins == 0 {
                return Err(invalid(b, "bins", self.bins, "must be in 1..=1024"));
            }
            Ok(())
        }
    }

    #[test]
    fn defaults_overrides_and_errors() {
        let p: P = parse_params("x", &[]).unwrap();
        assert_eq!(p.bins, 8);
        let p: P = parse_params("x", &[("bins".into(), "32".into()), ("alpha".into(), "inf".into())]).unwrap();
        assert_eq!(p.bins, 32);
        assert_eq!(p.alpha, f64::MAX);
        let e = parse_params::<P>("x", &[("bns".into(), "3".into())]).err().unwrap();
        assert!(e.to_string().contains("unknown parameter 'bns'"), "{e}");
        let e = parse_params::<P>("x", &[("bins".into(), "0".into())]).err().unwrap();
        assert!(e.to_string().contains("bins"), "{e}");
        let e = parse_params::<P>("x", &[("bins".into(), "-3".into())]).err().unwrap();
        assert!(e.to_string().contains("bins"), "{e}");
        assert!(split_kv(&["a=1".into(), "b".into()]).is_err());
    }
}
