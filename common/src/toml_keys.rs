//! Deserializing TOML text into a schema with errors that name the key path (`run.threshold`,
//! `services.camera.affinity`) and the line, shared by world files and launch files. Pure: the
//! caller reads the file and wraps [`KeyError`] in its own error type with the file's name.

use serde::de::DeserializeOwned;

/// A TOML text that is not valid or does not fit the schema.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct KeyError {
    /// The key path the error is about; `(file)` for a syntax error or the top level.
    pub key: String,
    /// The parser's message, with the line where it knows one (`... (line 3)`).
    pub message: String,
}

/// `text` with every number written out in more than 24 characters (a float such as 1e308 or
/// 1e-300 printed positionally, 309 digits long) in exponent form; no integer type of a
/// configuration file has that many digits.
pub fn compact_numbers(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(start) = rest.find(|c: char| c.is_ascii_digit() || c == '-' || c == '.') {
        out.push_str(&rest[..start]);
        let run = &rest[start..];
        let len = run
            .find(|c: char| !(c.is_ascii_digit() || c == '-' || c == '.'))
            .unwrap_or(run.len());
        let token = &run[..len];
        match token.parse::<f64>() {
            Ok(x) if len > 24 => out.push_str(&format!("{x:?}")),
            _ => out.push_str(token),
        }
        rest = &run[len..];
    }
    out.push_str(rest);
    out
}

/// Parses `text` into `T`; an error names the key path and the line.
pub fn parse<T: DeserializeOwned>(text: &str) -> Result<T, KeyError> {
    let error = |key: String, e: &toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let message = compact_numbers(e.message());
        let message = match line {
            Some(l) => format!("{message} (line {l})"),
            None => message,
        };
        KeyError { key, message }
    };
    let de = toml::Deserializer::parse(text).map_err(|e| error("(file)".into(), &e))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { "(file)".into() } else { key };
        error(key, e.inner())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        #[allow(dead_code)]
        run: Run,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Run {
        #[allow(dead_code)]
        seed: Option<u64>,
    }

    #[test]
    fn errors_name_the_key_path_and_the_line() {
        let e = parse::<File>("[run]\nseed = \"x\"\n").unwrap_err();
        assert_eq!(e.key, "run.seed");
        assert!(e.message.contains("line 2"), "{e}");
        let e = parse::<File>("[run]\nsede = 1\n").unwrap_err();
        assert_eq!(e.key, "run.sede");
        let e = parse::<File>("[run]\nseed = 1\nseed = 2\n").unwrap_err();
        assert_eq!(e.key, "(file)");
        assert!(e.message.contains("line 3"), "{e}");
        assert_eq!(
            compact_numbers(&format!("value {} and -{} or 12.5", 1e308, 1e-300)),
            "value 1e308 and -1e-300 or 12.5"
        );
        assert!(parse::<File>("[run]\nseed = 4\n").is_ok());
    }
}
