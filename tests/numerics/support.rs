//! What the engine tests share.

use cocoa::domain::{SpeciesSpec, Team};

/// 8 species x 15 robots over 4 traits (`a`..`d`), deterministic trait values: a team no
/// exact search covers.
pub fn big_team() -> Team {
    let species: Vec<SpeciesSpec> = (0..8)
        .map(|s| SpeciesSpec {
            name: format!("s{s}"),
            count: 15,
            traits: (0..4)
                .map(|u| 1.0 + ((s * 7 + u * 3) % 11) as f64)
                .collect(),
        })
        .collect();
    Team::new(&["a", "b", "c", "d"], &species).unwrap()
}
