//! The ranges every number that enters the service must lie in, and their checks.
//!
//! They are chosen so that no user of any unit ever meets them, and so that every quantity
//! derived from values inside them stays finite: a team total is at most
//! `MAX_SPECIES * MAX_COUNT * MAX_TRAIT = 2.6e20`; a normalised aggregate is a share of a total
//! (in `[0, 1]`); a reward's square is at most `1e30`, and a sum of squares over a whole mission
//! stays below `1e38`, far from `f64::MAX` (`1.8e308`). The GP standardises its targets, so
//! inside the reward range the scale does not matter (rewards of `1e9` and `1e-6` both learn).
//!
//! A trait value is 0 or at least [`MIN_TRAIT`]: subnormal trait values would make totals whose
//! reciprocals overflow.

use super::DomainError;

/// Largest magnitude of a reward (any task, any unit).
pub const MAX_REWARD: f64 = 1e15;
/// Largest trait value of one robot.
pub const MAX_TRAIT: f64 = 1e12;
/// Smallest positive trait value of one robot (0 is allowed too).
pub const MIN_TRAIT: f64 = 1e-9;
/// Most robots of one species.
pub const MAX_COUNT: u32 = 1_000_000;
/// Most tasks of a mission.
pub const MAX_TASKS: usize = 256;
/// Most species of a team.
pub const MAX_SPECIES: usize = 256;
/// Most traits of a team.
pub const MAX_TRAITS: usize = 64;
/// Most trials pending at once.
pub const MAX_PENDING: u32 = 1000;
/// Most trials planned (`horizon`).
pub const MAX_HORIZON: usize = 1_000_000;
/// Most demonstrations in one upload.
pub const MAX_DEMONSTRATIONS_PER_UPLOAD: usize = 1000;
/// Most demonstrations one mission holds.
pub const MAX_DEMONSTRATIONS: usize = 10_000;
/// Most points in one model read (they travel in the URL, which holds at most 60 KiB).
pub const MAX_MODEL_POINTS: usize = 4096;
/// Largest magnitude of a model query point in normalised coordinates (a share of the team
/// total): far outside the team's reach, but still finite in every kernel computation.
pub const MAX_NORMALISED_POINT: f64 = 1e6;

/// A reward: finite and at most [`MAX_REWARD`] in magnitude.
pub fn check_reward(value: f64, field: &str) -> Result<f64, DomainError> {
    if !value.is_finite() {
        return Err(DomainError::InvalidValue {
            field: field.to_string(),
            reason: "must be a finite number".into(),
        });
    }
    if value.abs() > MAX_REWARD {
        return Err(DomainError::InvalidValue {
            field: field.to_string(),
            reason: format!("{value:e} is outside [-{MAX_REWARD:e}, {MAX_REWARD:e}]"),
        });
    }
    Ok(value)
}

/// Every reward of a trial, with fields `rewards[m]`.
pub fn check_rewards(rewards: &[f64], field: &str) -> Result<(), DomainError> {
    for (m, &r) in rewards.iter().enumerate() {
        check_reward(r, &format!("{field}[{m}]"))?;
    }
    Ok(())
}

/// A trait value of one robot: 0, or in `[MIN_TRAIT, MAX_TRAIT]`.
pub fn check_trait(value: f64, field: &str) -> Result<(), DomainError> {
    let reason = if value.is_nan() {
        Some("not a number".to_string())
    } else if value.is_infinite() {
        Some("infinite".to_string())
    } else if value < 0.0 {
        Some("negative".to_string())
    } else if value > MAX_TRAIT {
        Some(format!("larger than {MAX_TRAIT:e}"))
    } else if value > 0.0 && value < MIN_TRAIT {
        Some(format!("positive but smaller than {MIN_TRAIT:e}; use 0"))
    } else {
        None
    };
    match reason {
        Some(reason) => Err(DomainError::InvalidTrait {
            field: field.to_string(),
            value,
            reason,
        }),
        None => Ok(()),
    }
}

/// A robot count of one species: at most [`MAX_COUNT`].
pub fn check_count(value: u32, field: &str) -> Result<(), DomainError> {
    if value > MAX_COUNT {
        return Err(DomainError::InvalidValue {
            field: field.to_string(),
            reason: format!("{value} robots; at most {MAX_COUNT} per species"),
        });
    }
    Ok(())
}

/// A list length: between 1 and `max`.
pub fn check_len(len: usize, max: usize, field: &str) -> Result<(), DomainError> {
    if len == 0 {
        return Err(DomainError::Empty {
            field: field.to_string(),
        });
    }
    if len > max {
        return Err(DomainError::InvalidValue {
            field: field.to_string(),
            reason: format!("{len} entries; at most {max}"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rewards_inside_the_range_pass_outside_name_the_field() {
        for ok in [0.0, -1.0, 1e-300, MAX_REWARD, -MAX_REWARD] {
            assert_eq!(check_reward(ok, "rewards[0]"), Ok(ok));
        }
        for bad in [f64::NAN, f64::INFINITY, 1e200, -1.1e15] {
            let err = check_reward(bad, "rewards[2]").unwrap_err();
            assert_eq!(err.field(), "rewards[2]");
        }
        assert_eq!(
            check_rewards(&[1.0, 2e15], "rewards").unwrap_err().field(),
            "rewards[1]"
        );
    }

    #[test]
    fn traits_are_zero_or_inside_the_range() {
        for ok in [0.0, MIN_TRAIT, 1.0, MAX_TRAIT] {
            assert!(check_trait(ok, "t").is_ok(), "{ok}");
        }
        for bad in [-1.0, 1e-300, 1e308, f64::NAN, f64::INFINITY] {
            assert_eq!(
                check_trait(bad, "species[0].traits[1]")
                    .unwrap_err()
                    .field(),
                "species[0].traits[1]"
            );
        }
    }

    #[test]
    fn derived_quantities_stay_finite_at_the_limits() {
        let total = MAX_SPECIES as f64 * f64::from(MAX_COUNT) * MAX_TRAIT;
        assert!(total.is_finite() && (1.0 / total).is_finite());
        let smallest = MIN_TRAIT;
        assert!((1.0 / smallest).is_finite());
        let squares = MAX_REWARD * MAX_REWARD * 1e8;
        assert!(squares.is_finite());
    }
}
