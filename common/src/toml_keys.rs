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

/// Parses `text` into `T`; an error names the key path and the line.
pub fn parse<T: DeserializeOwned>(text: &str) -> Result<T, KeyError> {
    let error = |key: String, e: &toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let message = match line {
            Some(l) => format!("{} (line {l})", e.message()),
            None => e.message().to_string(),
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
        assert!(parse::<File>("[run]\nseed = 4\n").is_ok());
    }
}
