//! Settings that cannot exist unvalidated.
//!
//! Uses: `error`. Used by: `equilibrium`, `synthesis` and its modes.
//!
//! A knob struct (Theorem 1's weights, the paper pipeline's or the certified search's
//! settings) implements [`Validate`]. Every public entry point that takes such settings
//! takes them as [`Validated<T>`], which only [`Validated::new`] makes (after
//! [`Validate::validate`] passed) and which gives read-only access: a stage never sees
//! settings nobody checked, and no stage checks them again. The knob structs keep public
//! fields, so a caller can still write `T { field, ..T::default() }` before validating.

use crate::error::DesignError;
use serde::{Serialize, Serializer};
use std::ops::Deref;

/// Settings that can say whether they are usable.
pub trait Validate {
    /// `Err` names the offending field and the range it must lie in.
    fn validate(&self) -> Result<(), String>;
}

/// Settings of type `T` that passed [`Validate::validate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Validated<T>(T);

impl<T: Validate> Validated<T> {
    /// Check `settings`; a refusal is [`DesignError::Settings`] with the field's message.
    pub fn new(settings: T) -> Result<Self, DesignError> {
        settings.validate().map_err(DesignError::Settings)?;
        Ok(Self(settings))
    }
}

impl<T> Validated<T> {
    /// The settings themselves.
    pub fn into_inner(self) -> T {
        self.0
    }
}

impl<T> Deref for Validated<T> {
    type Target = T;

    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T: Validate + Default> Default for Validated<T> {
    /// The defaults, validated like any other settings (`synthesis`'s tests check that
    /// every default passes).
    fn default() -> Self {
        Self::new(T::default()).expect("the default settings are valid")
    }
}

impl<T: Serialize> Serialize for Validated<T> {
    /// As `T` itself.
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.0.serialize(serializer)
    }
}
