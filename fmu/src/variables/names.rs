//! Structured names (FMI 2.0.4 §2.2.9): an id as one part of a name, quoted as a `Q-name`
//! when it is not an FMI identifier, and why a table cannot be built ([`VariablesError`]).
//!
//! May use: std only.

/// Why the table cannot be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VariablesError {
    #[error("id {id:?} cannot be written as an FMI structured name (character {ch:?} is not allowed even in a quoted name)")]
    Unrepresentable { id: String, ch: char },
    #[error("two variables are both called {name:?}")]
    Duplicate { name: String },
}

/// An id as one part of a structured name: itself if it is an FMI identifier, else a
/// quoted `Q-name` with `'`, `"`, `?` and `\` escaped.
pub fn name_part(id: &str) -> Result<String, VariablesError> {
    let mut chars = id.chars();
    let is_identifier = matches!(chars.next(), Some(c) if c == '_' || c.is_ascii_alphabetic())
        && chars.all(|c| c == '_' || c.is_ascii_alphanumeric());
    if is_identifier {
        return Ok(id.to_string());
    }
    const Q_PUNCT: &str = "!#$%&()*+,-./:;<>=?@[]^{}|~ ";
    let mut quoted = String::with_capacity(id.len() + 2);
    quoted.push('\'');
    for ch in id.chars() {
        match ch {
            '\'' | '"' | '?' | '\\' => {
                quoted.push('\\');
                quoted.push(ch);
            }
            c if c == '_' || c.is_ascii_alphanumeric() || Q_PUNCT.contains(c) => quoted.push(c),
            c => {
                return Err(VariablesError::Unrepresentable {
                    id: id.to_string(),
                    ch: c,
                })
            }
        }
    }
    quoted.push('\'');
    Ok(quoted)
}
