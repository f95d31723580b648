//! The core's errors that are their message: [`SettingError`] (and the `KEY=VALUE` lists that produce
//! it), and the macro that declares such errors (`skeleton::LayoutError`, `rig::RigMapError`).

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

/// Parses `KEY=VALUE` items separated by commas (the CLI's `--tracker`, `--stance` and `--noise realistic:…`) into
/// `(item, key, value)`; `what` names the settings in errors. An empty text gives none.
pub(crate) fn numeric_overrides<'a>(
    text: &'a str,
    what: &str,
) -> Result<Vec<(&'a str, &'a str, f64)>, crate::SettingError> {
    text.split(',')
        .map(str::trim)
        .filter(|i| !i.is_empty())
        .map(|item| {
            let (key, value) = item
                .split_once('=')
                .ok_or_else(|| format!("{what} setting `{item}`: expected KEY=VALUE"))?;
            let v: f64 = value
                .trim()
                .parse()
                .map_err(|e| format!("{what} setting `{item}`: {e}"))?;
            Ok((item, key.trim(), v))
        })
        .collect()
}
