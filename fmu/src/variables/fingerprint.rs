//! The table's fingerprint and the FMU's GUID: the interface as text, FNV-1a hashes
//! (128-bit for the GUID, 64-bit for the checksum of serialized FMU states) and the GUID
//! as a UUID.
//!
//! May use: the parent's table and [`super::types`], [`crate::design`] (its canonical JSON).

use super::types::{format_real, Initial, Unit};
use super::VariableTable;
use crate::design::Design;

impl VariableTable {
    /// The interface as text, one line per variable (what the GUID fingerprints).
    pub fn fingerprint_text(&self) -> String {
        let mut text = String::new();
        for v in &self.variables {
            text.push_str(&format!(
                "{}|{}|{}|{}|{}|{}|{}|{}|{}|{}\n",
                v.name,
                v.value_reference,
                v.var_type.as_str(),
                v.causality.as_str(),
                v.variability.as_str(),
                v.initial.map_or("", Initial::as_str),
                v.unit.map_or("", Unit::name),
                v.start.map(|s| s.to_string()).unwrap_or_default(),
                v.min.map(format_real).unwrap_or_default(),
                v.max.map(format_real).unwrap_or_default(),
            ));
        }
        text
    }
}

/// 128-bit FNV-1a (Fowler–Noll–Vo) of `bytes`.
pub fn fnv1a_128(bytes: &[u8]) -> u128 {
    const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
    const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
    bytes
        .iter()
        .fold(OFFSET, |h, &b| (h ^ u128::from(b)).wrapping_mul(PRIME))
}

/// 64-bit FNV-1a of `bytes` (the checksum of serialized FMU states).
pub fn fnv1a_64(bytes: &[u8]) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    bytes
        .iter()
        .fold(OFFSET, |h, &b| (h ^ u64::from(b)).wrapping_mul(PRIME))
}

/// The GUID of an FMU built from `design`: FNV-1a-128 of the interface version, the
/// variable table and the design's canonical JSON, written as a UUID (version nibble 8,
/// "custom", RFC 9562; variant 10).
pub fn guid(table: &VariableTable, design: &Design) -> String {
    let mut text = format!("dcmg-fmu {} interface\n", env!("CARGO_PKG_VERSION"));
    text.push_str(&table.fingerprint_text());
    text.push_str("design\n");
    text.push_str(&design.to_json_pretty());
    let h = fnv1a_128(text.as_bytes());
    let h = (h & !(0xf_u128 << 76)) | (0x8_u128 << 76);
    let h = (h & !(0x3_u128 << 62)) | (0x2_u128 << 62);
    let hex = format!("{h:032x}");
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}
