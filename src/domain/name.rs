//! Names of tasks, traits and species: non-empty, trimmed, bounded, printable.

use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::fmt;

use super::DomainError;

/// The longest name accepted, in characters.
pub const MAX_NAME_LEN: usize = 128;

/// A validated name (task, trait or species).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Name(String);

impl Name {
    /// Validates `raw` as the value of `field`.
    pub fn parse(raw: &str, field: &str) -> Result<Self, DomainError> {
        let trimmed = raw.trim();
        let invalid = |reason: &str| DomainError::InvalidName {
            field: field.to_string(),
            reason: reason.to_string(),
        };
        if trimmed.is_empty() {
            return Err(invalid("must not be empty"));
        }
        if trimmed.chars().count() > MAX_NAME_LEN {
            return Err(invalid(&format!("longer than {MAX_NAME_LEN} characters")));
        }
        if trimmed.chars().any(char::is_control) {
            return Err(invalid("contains control characters"));
        }
        Ok(Name(trimmed.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for Name {
    type Error = DomainError;
    fn try_from(value: String) -> Result<Self, Self::Error> {
        Name::parse(&value, "name")
    }
}

impl From<Name> for String {
    fn from(value: Name) -> Self {
        value.0
    }
}

impl AsRef<str> for Name {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Parses a non-empty list of unique names; `field` is the list's name (`tasks`, `traits`).
pub fn unique_names<S: AsRef<str>>(raw: &[S], field: &str) -> Result<Vec<Name>, DomainError> {
    if raw.is_empty() {
        return Err(DomainError::Empty {
            field: field.to_string(),
        });
    }
    let mut seen = HashSet::new();
    raw.iter()
        .enumerate()
        .map(|(i, r)| {
            let name = Name::parse(r.as_ref(), &format!("{field}[{i}]"))?;
            if !seen.insert(name.clone()) {
                return Err(DomainError::DuplicateName {
                    field: format!("{field}[{i}]"),
                    name: name.0,
                });
            }
            Ok(name)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_trimmed_and_validated() {
        assert_eq!(Name::parse("  drone ", "f").unwrap().as_str(), "drone");
        assert!(matches!(
            Name::parse("   ", "tasks[0]"),
            Err(DomainError::InvalidName { field, .. }) if field == "tasks[0]"
        ));
        assert!(Name::parse("a\nb", "f").is_err());
        assert!(Name::parse(&"x".repeat(MAX_NAME_LEN + 1), "f").is_err());
    }

    #[test]
    fn duplicate_names_name_the_second_occurrence() {
        let err = unique_names(&["a", "b", " a"], "tasks").unwrap_err();
        assert_eq!(
            err,
            DomainError::DuplicateName {
                field: "tasks[2]".into(),
                name: "a".into()
            }
        );
        assert!(matches!(
            unique_names::<&str>(&[], "traits"),
            Err(DomainError::Empty { .. })
        ));
    }
}
