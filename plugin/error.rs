//! The core's error for settings given as text.

/// A setting, option or name given as text (a CLI flag, a setup file's value, a URI's query, `KEY=VALUE`
/// overrides) that does not parse or is out of range. Its text names the setting, the value given and
/// what was expected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct SettingError {
    /// What was wrong, in words.
    pub message: String,
}

impl From<String> for SettingError {
    fn from(message: String) -> Self {
        Self { message }
    }
}

impl From<&str> for SettingError {
    fn from(message: &str) -> Self {
        message.to_string().into()
    }
}

/// Code that reports errors as text (the CLI) takes a setting's error as its message.
impl From<SettingError> for String {
    fn from(e: SettingError) -> Self {
        e.message
    }
}
