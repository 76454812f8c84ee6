//! Closed sets of values chosen by name (pipeline modes, evaluation modes, devices): their names,
//! one line of help each, `Display` and `FromStr`, so that the library's types need no CLI
//! parser. `cli::choice_parser` offers them to clap.

/// A value chosen by name from a closed set.
pub trait Choice: Copy + PartialEq + Send + Sync + 'static {
    /// Every value, in the order the CLI lists them.
    const ALL: &'static [Self];
    fn name(self) -> &'static str;
    /// What the value does, in one line.
    fn help(self) -> &'static str;
}

/// The value of `T` named `s`; the error lists every name.
pub fn parse<T: Choice>(s: &str) -> Result<T, String> {
    T::ALL
        .iter()
        .copied()
        .find(|v| v.name() == s)
        .ok_or_else(|| {
            let names: Vec<&str> = T::ALL.iter().map(|v| v.name()).collect();
            format!("unknown value {s:?}: use one of {}", names.join(", "))
        })
}

/// Implements [`Choice`], `Display` and `FromStr` for an enum from `Variant => "name": "help"`
/// lines, one per variant.
macro_rules! choice {
    ($ty:ident { $($variant:ident => $name:literal : $help:literal),+ $(,)? }) => {
        impl $crate::choice::Choice for $ty {
            const ALL: &'static [Self] = &[$($ty::$variant),+];
            fn name(self) -> &'static str {
                match self { $($ty::$variant => $name),+ }
            }
            fn help(self) -> &'static str {
                match self { $($ty::$variant => $help),+ }
            }
        }
        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str($crate::choice::Choice::name(*self))
            }
        }
        impl std::str::FromStr for $ty {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                $crate::choice::parse(s)
            }
        }
    };
}
pub(crate) use choice;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluation::EvalMode;
    use crate::inference::Device;
    use crate::pipeline::Mode;

    fn round_trips<
        T: Choice + std::fmt::Debug + std::str::FromStr<Err = String> + std::fmt::Display,
    >() {
        for &v in T::ALL {
            assert_eq!(v.to_string().parse::<T>(), Ok(v));
            assert!(!v.help().is_empty());
        }
        let err = "no-such-value".parse::<T>().unwrap_err();
        assert!(
            err.contains("no-such-value") && T::ALL.iter().all(|v| err.contains(v.name())),
            "{err}"
        );
    }

    #[test]
    fn every_choice_round_trips_through_its_name_and_unknown_names_list_the_choices() {
        round_trips::<Mode>();
        round_trips::<EvalMode>();
        round_trips::<Device>();
        assert_eq!(Mode::default().name(), "fused");
        assert_eq!(Mode::ALL.len(), 4);
        assert_eq!(EvalMode::ALL.len(), 5);
    }
}
