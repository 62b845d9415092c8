//! The FMI 2.0 co-simulation C shell (work in progress; see issue 4).
