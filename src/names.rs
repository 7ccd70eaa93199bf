//! The one way a closed set of names is written in checkup: an enum whose variants each have the
//! spelling used in files (manifests, `checkup.toml`, bundles, JSON), with `ALL`, `NAMES`,
//! `as_str`, [`Display`](std::fmt::Display), [`FromStr`](std::str::FromStr) and serde derived from
//! that one list.
//!
//! ```
//! checkup::string_enum!(
//!     /// A colour.
//!     Colour { Red => "red", Green => "green" }
//! );
//! assert_eq!("green".parse::<Colour>(), Ok(Colour::Green));
//! assert_eq!(Colour::Red.to_string(), "red");
//! assert_eq!("blue".parse::<Colour>().unwrap_err(), "one of \"red\", \"green\"");
//! ```

/// Declares a string enum (see the [module docs](crate::names)). The parse error is the text
/// `one of "a", "b"`, for messages such as ``model.mode must be one of "stateless", "stateful"``.
#[macro_export]
macro_rules! string_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $var:ident => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $s)] $var),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var),+];
            /// Every accepted spelling, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($s),+];
            /// The spelling used in files.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$var => $s),+ }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok($name::$var),)+
                    _ => Err($crate::names::one_of(Self::NAMES)),
                }
            }
        }
    };
}

/// `one of "a", "b"`: the accepted spellings, for error messages.
pub fn one_of(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    format!("one of {}", quoted.join(", "))
}
