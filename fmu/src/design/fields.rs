//! The field-naming reader of the design file: a JSON object read field by field, so
//! that every refusal names the field's path (`secondary.links[2]`, [`FieldError`]) and
//! what is left becomes the struct's `extra`.
//!
//! May use: the parent's [`super::Extra`], serde_json.

use super::Extra;

/// A JSON field that does not have the type its struct needs: `field` is its path
/// (`secondary.certificate.tried[1].status`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} {message}")]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

/// A JSON object read field by field: every refusal names the field's path; what is left
/// is the struct's `extra`.
pub(super) struct Fields {
    pub(super) path: String,
    pub(super) map: Extra,
}

impl Fields {
    pub(super) fn of(value: serde_json::Value, path: &str) -> Result<Fields, FieldError> {
        match value {
            serde_json::Value::Object(map) => Ok(Fields {
                path: path.to_string(),
                map,
            }),
            other => Err(FieldError {
                field: path.to_string(),
                message: format!("must be an object, got {other}"),
            }),
        }
    }

    pub(super) fn path(&self, key: &str) -> String {
        format!("{}.{key}", self.path)
    }

    fn parse<T: serde::de::DeserializeOwned>(
        &self,
        key: &str,
        value: serde_json::Value,
    ) -> Result<T, FieldError> {
        serde_json::from_value(value.clone()).map_err(|e| FieldError {
            field: self.path(key),
            message: format!("has the wrong type ({e}), got {value}"),
        })
    }

    /// A field that must be present.
    pub(super) fn required<T: serde::de::DeserializeOwned>(
        &mut self,
        key: &str,
    ) -> Result<T, FieldError> {
        match self.map.remove(key) {
            Some(value) => self.parse(key, value),
            None => Err(FieldError {
                field: self.path(key),
                message: "is missing".to_string(),
            }),
        }
    }

    /// A field that may be absent or `null`.
    pub(super) fn optional<T: serde::de::DeserializeOwned>(
        &mut self,
        key: &str,
    ) -> Result<Option<T>, FieldError> {
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(value) => self.parse(key, value).map(Some),
        }
    }

    /// A nested object (or `null` → `None`), read by its own field-naming parser.
    pub(super) fn nested<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Option<T>, FieldError> {
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(value) => read(value, &self.path(key)).map(Some),
        }
    }

    /// An array whose entries are read by `read` (absent or `null` → `None`).
    pub(super) fn list<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Option<Vec<T>>, FieldError> {
        let path = self.path(key);
        match self.map.remove(key) {
            None | Some(serde_json::Value::Null) => Ok(None),
            Some(serde_json::Value::Array(items)) => items
                .into_iter()
                .enumerate()
                .map(|(i, item)| read(item, &format!("{path}[{i}]")))
                .collect::<Result<Vec<T>, _>>()
                .map(Some),
            Some(other) => Err(FieldError {
                field: path,
                message: format!("must be an array, got {other}"),
            }),
        }
    }

    /// An array of nested objects (absent or `null` → empty).
    pub(super) fn nested_list<T>(
        &mut self,
        key: &str,
        read: fn(serde_json::Value, &str) -> Result<T, FieldError>,
    ) -> Result<Vec<T>, FieldError> {
        self.list(key, read).map(Option::unwrap_or_default)
    }
}
