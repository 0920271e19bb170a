//! Builder parameters: plain structs whose `Default` holds the authors' values, parsed from
//! `key=value` pairs laid over those defaults, range-checked, and serialised into every result.

use serde::{de::DeserializeOwned, Serialize};

/// Why a builder could not be made or could not build.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// A parameter name the builder does not have.
    #[error("builder {builder}: unknown parameter '{name}' (known: {known})")]
    UnknownParam {
        /// The builder's registry name.
        builder: String,
        /// The parameter asked for.
        name: String,
        /// The builder's parameter names, comma-separated.
        known: String,
    },
    /// A value that does not parse or is out of range.
    #[error("builder {builder}: parameter '{name}' = {value}: {reason}")]
    InvalidParam {
        /// The builder's registry name.
        builder: String,
        /// The parameter.
        name: String,
        /// The value given, as written.
        value: String,
        /// What the value must be.
        reason: String,
    },
    /// No builder of this name is in the registry.
    #[error("unknown builder '{0}' (see `bvhq builders`)")]
    UnknownBuilder(String),
    /// The scene cannot be built over (an input error naming the scene).
    #[error("{0}")]
    Input(#[from] bvhq_core::InputError),
    /// Anything else, in words (a malformed `key=value` argument, say).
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
    for (k, v) in kv {
        let obj = json.as_object_mut().expect("params are a struct");
        if !obj.contains_key(k) {
            let known: Vec<&str> = obj.keys().map(|s| s.as_str()).collect();
            return Err(BuildError::UnknownParam { builder: builder.into(), name: k.clone(), known: known.join(", ") });
        }
        let value = match v.trim() {
            "inf" | "+inf" | "infinity" => serde_json::json!(f64::MAX),
            t => serde_json::from_str(t).unwrap_or_else(|_| serde_json::Value::String(t.to_string())),
        };
        obj.insert(k.clone(), value);
        // Check each override as it is laid on, so that an error names its parameter and value.
        if let Err(e) = serde_json::from_value::<P>(json.clone()) {
            return Err(BuildError::InvalidParam {
                builder: builder.into(),
                name: k.clone(),
                value: v.clone(),
                reason: e.to_string(),
            });
        }
    }
    check_cost_constants(builder, &json)?;
    let p: P = serde_json::from_value(json).expect("checked above");
    p.check(builder)?;
    Ok(p)
}

/// The SAH cost constants, wherever a builder (or a nested start builder) has them, must be
/// finite and in (0, 1e6]: one rule for every builder.
fn check_cost_constants(builder: &str, json: &serde_json::Value) -> Result<(), BuildError> {
    if let Some(obj) = json.as_object() {
        for (k, v) in obj {
            if k == "c_inn" || k == "c_tri" {
                let x = v.as_f64().unwrap_or(f64::NAN);
                if !(x > 0.0 && x <= 1e6) {
                    return Err(invalid(builder, k, v, "must be a cost in (0, 1e6]"));
                }
            } else if v.is_object() {
                check_cost_constants(builder, v)?;
            }
        }
    }
    Ok(())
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
        assert!(e.to_string().contains("'bins' = -3"), "{e}");
        let e = parse_params::<P>("x", &[("alpha".into(), "1".into()), ("bins".into(), "abc".into())]).err().unwrap();
        assert!(e.to_string().contains("'bins' = abc"), "{e}");
        assert!(split_kv(&["a=1".into(), "b".into()]).is_err());
    }
}
