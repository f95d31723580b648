//! The core's errors that are their message: [`SettingError`], and the macro that declares such errors
//! (`skeleton::LayoutError`, `rig::RigMapError`).

/// Declares an error type that is its message (`Clone`, `PartialEq`, `thiserror::Error` showing the
/// message), made from a `String` or `&str` and turned back into a `String` for code that reports errors as
/// text (the CLI's `?`).
macro_rules! message_error {
    ($(#[$meta:meta])* $name:ident) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
        #[error("{message}")]
        pub struct $name {
            /// What was wrong, in words.
            pub message: String,
        }

        impl From<String> for $name {
            fn from(message: String) -> Self {
                Self { message }
            }
        }

        impl From<&str> for $name {
            fn from(message: &str) -> Self {
                message.to_string().into()
            }
        }

        impl From<$name> for String {
            fn from(e: $name) -> Self {
                e.message
            }
        }
    };
}
pub(crate) use message_error;

message_error! {
    /// A setting, option or name given as text (a CLI flag, a setup file's value, a URI's query,
    /// `KEY=VALUE` overrides) that does not parse or is out of range. Its text names the setting, the value
    /// given and what was expected.
    SettingError
}
