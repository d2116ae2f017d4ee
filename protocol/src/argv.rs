//! The command lines one murmur process hands another: `murmur run` starts `murmur-world`, the
//! world starts one `murmur-agent` per robot.
//!
//! Each child's flags are a typed struct (clap parses it on the child's side); the parent fills
//! in the struct and turns it back into argv here, so no process rebuilds a command line from
//! strings of its own. Every struct that does so has a round-trip test (parse of its argv
//! equals itself), which is what keeps the two spellings of a flag from drifting apart.

use std::ffi::OsString;
use std::fmt::Display;
use std::path::Path;

/// An argument vector under construction, without the program name.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Argv(Vec<OsString>);

impl Argv {
    pub fn new() -> Self {
        Self::default()
    }

    /// `--name value`.
    pub fn flag(mut self, name: &str, value: impl Display) -> Self {
        self.0.push(name.into());
        self.0.push(value.to_string().into());
        self
    }

    /// `--name value` when there is a value.
    pub fn opt(self, name: &str, value: Option<impl Display>) -> Self {
        match value {
            Some(v) => self.flag(name, v),
            None => self,
        }
    }

    /// `--name PATH`, the path as it is (not necessarily UTF-8).
    pub fn path(mut self, name: &str, value: &Path) -> Self {
        self.0.push(name.into());
        self.0.push(value.as_os_str().to_owned());
        self
    }

    /// `--name PATH` when there is one.
    pub fn opt_path(self, name: &str, value: Option<&Path>) -> Self {
        match value {
            Some(p) => self.path(name, p),
            None => self,
        }
    }

    /// `--name` alone, when `on`.
    pub fn switch(mut self, name: &str, on: bool) -> Self {
        if on {
            self.0.push(name.into());
        }
        self
    }

    /// `--name v` once per value (a repeatable flag).
    pub fn each<T: Display>(self, name: &str, values: impl IntoIterator<Item = T>) -> Self {
        values.into_iter().fold(self, |a, v| a.flag(name, v))
    }

    pub fn into_vec(self) -> Vec<OsString> {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_flags_in_order_and_skips_absent_ones() {
        let v = Argv::new()
            .flag("--a", 1)
            .opt("--b", None::<u8>)
            .opt("--c", Some(2.5))
            .path("--d", Path::new("/x y"))
            .switch("--e", false)
            .switch("--f", true)
            .each("--g", ["1@2", "3@4"])
            .into_vec();
        let want = [
            "--a", "1", "--c", "2.5", "--d", "/x y", "--f", "--g", "1@2", "--g", "3@4",
        ];
        assert_eq!(v, want.map(OsString::from));
    }
}
