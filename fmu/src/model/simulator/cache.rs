//! The caches of [`Simulator`](super::Simulator)'s step matrices: the key of a matrix (the
//! bits of h and of every parameter and input it depends on) and the most-recently-used
//! lists the exact and the adaptive step keep.
//!
//! May use: the model's [`Parameters`], [`Inputs`] and [`ControlMode`].

use crate::model::{ControlMode, Inputs, Parameters};
use std::sync::Arc;

/// How many step matrices (distinct h / A pairs) are kept.
const CACHE_SIZE: usize = 8;

/// The cache key of a step matrix: h, mode, layers and the exchange's form (held or
/// continuous), then the bits of every parameter and input the matrix depends on, in the
/// order of [`key_parts`], then the secondary links and their switches ([`key_links`]).
fn key_head(h: Option<f64>, p: &Parameters, u: &Inputs) -> [u64; 3] {
    let l = u.layers;
    [
        h.map_or(u64::MAX, f64::to_bits),
        match p.mode {
            ControlMode::Dissipativity => 0,
            ControlMode::Droop => 1,
        },
        (l.steady_state as u64)
            | (l.local as u64) << 1
            | (l.distributed as u64) << 2
            | (l.secondary as u64) << 3
            | (u.y_hat.is_some() as u64) << 4,
    ]
}

fn key_parts<'a>(p: &'a Parameters, u: &'a Inputs) -> [&'a [f64]; 12] {
    [
        &p.kp,
        &p.ki,
        &p.kc,
        p.k.as_slice(),
        &u.load_y,
        &p.droop.d,
        std::slice::from_ref(&p.droop.k_avg),
        &p.plant.r_t,
        &p.plant.l_t,
        &p.plant.c_t,
        &p.plant.line_r,
        &p.plant.line_l,
    ]
}

/// The secondary links (ends, gains) and their switches as key words, 4 per link.
fn key_links<'a>(p: &'a Parameters, u: &'a Inputs) -> impl Iterator<Item = u64> + 'a {
    p.secondary.links.iter().enumerate().flat_map(|(k, l)| {
        let up = u.links_up.get(k).copied().unwrap_or(true) as u64;
        [
            l.i as u64 | (l.j as u64) << 32,
            l.k.to_bits(),
            l.k_p.to_bits(),
            up,
        ]
    })
}

pub(super) fn matrix_key(h: Option<f64>, p: &Parameters, u: &Inputs) -> Vec<u64> {
    let parts = key_parts(p, u);
    let mut key = Vec::with_capacity(
        3 + parts.iter().map(|s| s.len()).sum::<usize>() + 4 * p.secondary.links.len(),
    );
    key.extend(key_head(h, p, u));
    for part in parts {
        key.extend(part.iter().map(|v| v.to_bits()));
    }
    key.extend(key_links(p, u));
    key
}

/// Does `key` equal `matrix_key(h, p, u)`? (Compared slice by slice, without allocating.)
fn key_matches(key: &[u64], h: Option<f64>, p: &Parameters, u: &Inputs) -> bool {
    let parts = key_parts(p, u);
    let links = 4 * p.secondary.links.len();
    if key.len() != 3 + parts.iter().map(|s| s.len()).sum::<usize>() + links
        || key[..3] != key_head(h, p, u)
    {
        return false;
    }
    let mut off = 3;
    for part in parts {
        let stored = &key[off..off + part.len()];
        if !stored.iter().zip(part).all(|(k, v)| *k == v.to_bits()) {
            return false;
        }
        off += part.len();
    }
    key[off..].iter().copied().eq(key_links(p, u))
}

/// Position of the entry whose key is `matrix_key(h, p, u)`.
pub(super) fn position<T>(
    cache: &[(Vec<u64>, Arc<T>)],
    h: Option<f64>,
    p: &Parameters,
    u: &Inputs,
) -> Option<usize> {
    cache.iter().position(|(k, _)| key_matches(k, h, p, u))
}

pub(super) fn lookup<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, key: &[u64]) -> Option<Arc<T>> {
    let pos = cache.iter().position(|(k, _)| k.as_slice() == key)?;
    lookup_at(cache, pos)
}

/// Move entry `pos` to the front and return its matrix.
pub(super) fn lookup_at<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, pos: usize) -> Option<Arc<T>> {
    if pos == 0 {
        return cache.first().map(|e| e.1.clone());
    }
    let entry = cache.remove(pos);
    let m = entry.1.clone();
    cache.insert(0, entry);
    Some(m)
}

pub(super) fn store<T>(cache: &mut Vec<(Vec<u64>, Arc<T>)>, key: Vec<u64>, m: Arc<T>) {
    cache.insert(0, (key, m));
    cache.truncate(CACHE_SIZE);
}
