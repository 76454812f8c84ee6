//! Closed sets of values chosen by name (pipeline modes, evaluation modes, devices): their names,
//! one line of help each, `Display` and `FromStr`, so that the library's types need no CLI
//! parser. With the `clap` feature, [`choice_parser`] offers them to clap.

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

/// The values of a [`Choice`] as clap's possible values, each with its help.
#[cfg(any(test, feature = "clap"))]
pub fn choice_parser<T: Choice>() -> impl clap::builder::TypedValueParser<Value = T> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    PossibleValuesParser::new(T::ALL.iter().map(|v| PossibleValue::new(v.name()).help(v.help())))
        .map(|name| parse::<T>(&name).expect("a listed name"))
}

/// Implements [`Choice`], `Display` and `FromStr` for an enum from `Variant => "name": "help"`
/// lines, one per variant (exported: the binary's evaluation modes are a `Choice` too).
#[macro_export]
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
pub use choice;
