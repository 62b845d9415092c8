//! FMU states (see the parent's "FMU states"): snapshots of the instance's [`Data`]
//! under process-wide unique handles (never pointers; an unknown, freed or foreign
//! handle is refused), and their serialization through [`super::snapshot`].
//!
//! May use: the parent's [`Instance`] and [`Data`], [`super::error`], [`super::phase`],
//! [`super::snapshot`].

use super::error::FmiError;
use super::phase::Function;
use super::snapshot;
use super::{Data, Instance};
use std::sync::atomic::{AtomicU64, Ordering};

/// Handles of FMU states, unique in the process (never 0).
static NEXT_HANDLE: AtomicU64 = AtomicU64::new(1);

impl Instance {
    /// `fmi2GetFMUstate`: a new handle, or overwrite `existing`.
    pub fn get_fmu_state(&mut self, existing: Option<u64>) -> Result<u64, FmiError> {
        self.check_phase(Function::GetFmuState)?;
        let handle = match existing {
            Some(h) if self.snapshots.contains_key(&h) => h,
            Some(h) => {
                return Err(FmiError::UnknownFmuState {
                    function: Function::GetFmuState.name(),
                    handle: h,
                })
            }
            None => NEXT_HANDLE.fetch_add(1, Ordering::Relaxed),
        };
        self.snapshots.insert(handle, self.data.clone());
        Ok(handle)
    }

    fn snapshot(&self, function: Function, handle: u64) -> Result<&Data, FmiError> {
        self.snapshots
            .get(&handle)
            .ok_or(FmiError::UnknownFmuState {
                function: function.name(),
                handle,
            })
    }

    /// `fmi2SetFMUstate`.
    pub fn set_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::SetFmuState)?;
        self.data = self.snapshot(Function::SetFmuState, handle)?.clone();
        self.held = false;
        Ok(())
    }

    /// `fmi2FreeFMUstate`.
    pub fn free_fmu_state(&mut self, handle: u64) -> Result<(), FmiError> {
        self.check_phase(Function::FreeFmuState)?;
        self.snapshots
            .remove(&handle)
            .map(|_| ())
            .ok_or(FmiError::UnknownFmuState {
                function: Function::FreeFmuState.name(),
                handle,
            })
    }

    /// `fmi2SerializeFMUstate` / `fmi2SerializedFMUstateSize`: the bytes of a snapshot.
    pub fn serialize_fmu_state(
        &mut self,
        function: Function,
        handle: u64,
    ) -> Result<Vec<u8>, FmiError> {
        self.check_phase(function)?;
        let data = self.snapshot(function, handle)?;
        Ok(snapshot::encode(&self.guid, data))
    }

    /// `fmi2DeSerializeFMUstate`: a new handle holding the decoded snapshot.
    pub fn deserialize_fmu_state(&mut self, bytes: &[u8]) -> Result<u64, FmiError> {
        self.check_phase(Function::DeserializeFmuState)?;
        let data = snapshot::decode(bytes, &self.guid, &self.design)
            .map_err(|reason| FmiError::CorruptState { reason })?;
        let handle = NEXT_HANDLE.fetch_add(1, Ordering::Relaxed);
        self.snapshots.insert(handle, data);
        Ok(handle)
    }

    /// Number of FMU states this instance holds (for leak tests).
    pub fn n_fmu_states(&self) -> usize {
        self.snapshots.len()
    }
}
