//! TOML parsing whose errors name the key path at fault, for the config
//! file and the pack profiles alike.

use serde::de::DeserializeOwned;

/// Parses TOML into `T`, reporting failures as `(key path, message)`. The
/// message carries the line and column when the parser knows them.
pub fn parse_toml<T: DeserializeOwned>(text: &str) -> Result<T, (String, String)> {
    let position = |span: Option<std::ops::Range<usize>>| {
        span.map(|s| {
            let before = &text[..s.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            format!(" (line {line}, column {col})")
        })
        .unwrap_or_default()
    };
    let de = toml::Deserializer::parse(text).map_err(|e| {
        (
            String::new(),
            format!("{}{}", e.message(), position(e.span())),
        )
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        let inner = e.into_inner();
        let key = if key == "." { String::new() } else { key };
        // A missing field's path is its table's: name the field itself.
        let key = match missing_field(inner.message()) {
            Some(field) if key.is_empty() => field.to_string(),
            Some(field) => format!("{key}.{field}"),
            None => key,
        };
        (
            key,
            format!("{}{}", inner.message(), position(inner.span())),
        )
    })
}

/// The field serde reports missing, from its message "missing field `x`".
fn missing_field(message: &str) -> Option<&str> {
    message
        .strip_prefix("missing field `")?
        .split_once('`')
        .map(|(field, _)| field)
}
