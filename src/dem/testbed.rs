//! Small settled beds shared by the solver's tests (each built once per test binary).

use super::bed::{Bed, BedBuilder};
use crate::spec::RunSpec;
use std::sync::OnceLock;

const SMALL: &str = "[bed]\nwidth = 0.030\nlength = 0.030\nheight = 0.020\nseed = 3\n\
                     [intruder]\nradius = 0.0045\nheight = 0.008\nvelocity = 0.1\n";

/// A ~550-grain bed in a 30 × 30 mm box with a 4.5 mm intruder, fast enough for tests.
pub fn small_spec() -> RunSpec {
    RunSpec::from_toml(SMALL).expect("the test spec is valid")
}

pub fn small_bed() -> &'static Bed {
    static BED: OnceLock<Bed> = OnceLock::new();
    BED.get_or_init(|| BedBuilder::new(&small_spec()).build())
}

/// [`small_spec`] with periodic sides.
pub fn small_periodic_spec() -> RunSpec {
    RunSpec::from_toml(&SMALL.replace("seed = 3\n", "seed = 3\nlateral = \"periodic\"\n"))
        .expect("the test spec is valid")
}

pub fn small_periodic_bed() -> &'static Bed {
    static BED: OnceLock<Bed> = OnceLock::new();
    BED.get_or_init(|| BedBuilder::new(&small_periodic_spec()).build())
}
