//! modelDescription.xml for FMI 2.0 co-simulation (work in progress; see issue 4).
