//! The shipped configuration files, compiled into the binary: they are the defaults, so that
//! `birotor demo` works from any folder. A file on disk at the same path wins (see
//! [`super::Origin::locate`]). `tests/any_folder.rs` checks that this table is the directory.

/// What a shipped file is read as (the shell maps each to its type).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Scenario,
    Daemon,
    Sitl,
    Vehicle,
    Laws,
    Quad,
    Detector,
    Plant,
    Campaign,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Scenario => "scenario",
            Kind::Daemon => "daemon",
            Kind::Sitl => "sitl",
            Kind::Vehicle => "vehicle",
            Kind::Laws => "laws",
            Kind::Quad => "quad",
            Kind::Detector => "detector",
            Kind::Plant => "plant",
            Kind::Campaign => "campaign",
        }
    }
}

/// One shipped file: its name in `config/`, what it is, its text.
#[derive(Debug, Clone, Copy)]
pub struct File {
    pub name: &'static str,
    pub kind: Kind,
    pub text: &'static str,
}

const fn file(name: &'static str, kind: Kind, text: &'static str) -> File {
    File { name, kind, text }
}

/// The folder of the shipped files, as the default paths (`config/daemon.toml`) name it.
pub const DIR: &str = "config";

/// Every file in `config/`, sorted by name.
pub const FILES: &[File] = &[
    file(
        "campaign-ideal.toml",
        Kind::Campaign,
        include_str!("../../config/campaign-ideal.toml"),
    ),
    file(
        "campaign-no-esc.toml",
        Kind::Campaign,
        include_str!("../../config/campaign-no-esc.toml"),
    ),
    file(
        "campaign-nominal.toml",
        Kind::Campaign,
        include_str!("../../config/campaign-nominal.toml"),
    ),
    file(
        "campaign-partial.toml",
        Kind::Campaign,
        include_str!("../../config/campaign-partial.toml"),
    ),
    file(
        "campaign-x450.toml",
        Kind::Campaign,
        include_str!("../../config/campaign-x450.toml"),
    ),
    file(
        "campaign.toml",
        Kind::Campaign,
        include_str!("../../config/campaign.toml"),
    ),
    file(
        "case-study-628.toml",
        Kind::Scenario,
        include_str!("../../config/case-study-628.toml"),
    ),
    file(
        "case-study-printed-fo.toml",
        Kind::Scenario,
        include_str!("../../config/case-study-printed-fo.toml"),
    ),
    file(
        "case-study-roll.toml",
        Kind::Scenario,
        include_str!("../../config/case-study-roll.toml"),
    ),
    file(
        "case-study-x.toml",
        Kind::Scenario,
        include_str!("../../config/case-study-x.toml"),
    ),
    file(
        "case-study.toml",
        Kind::Scenario,
        include_str!("../../config/case-study.toml"),
    ),
    file(
        "daemon-case-study.toml",
        Kind::Daemon,
        include_str!("../../config/daemon-case-study.toml"),
    ),
    file(
        "daemon-x450.toml",
        Kind::Daemon,
        include_str!("../../config/daemon-x450.toml"),
    ),
    file(
        "daemon.toml",
        Kind::Daemon,
        include_str!("../../config/daemon.toml"),
    ),
    file(
        "detector.toml",
        Kind::Detector,
        include_str!("../../config/detector.toml"),
    ),
    file(
        "envelope.toml",
        Kind::Scenario,
        include_str!("../../config/envelope.toml"),
    ),
    file(
        "hover-x450.toml",
        Kind::Scenario,
        include_str!("../../config/hover-x450.toml"),
    ),
    file(
        "hover.toml",
        Kind::Scenario,
        include_str!("../../config/hover.toml"),
    ),
    file(
        "laws-chapter.toml",
        Kind::Laws,
        include_str!("../../config/laws-chapter.toml"),
    ),
    file(
        "laws-x450.toml",
        Kind::Laws,
        include_str!("../../config/laws-x450.toml"),
    ),
    file(
        "laws.toml",
        Kind::Laws,
        include_str!("../../config/laws.toml"),
    ),
    file(
        "pelican.toml",
        Kind::Vehicle,
        include_str!("../../config/pelican.toml"),
    ),
    file(
        "quad.toml",
        Kind::Quad,
        include_str!("../../config/quad.toml"),
    ),
    file(
        "realistic.toml",
        Kind::Plant,
        include_str!("../../config/realistic.toml"),
    ),
    file(
        "sitl-case-study.toml",
        Kind::Sitl,
        include_str!("../../config/sitl-case-study.toml"),
    ),
    file(
        "sitl-hover.toml",
        Kind::Sitl,
        include_str!("../../config/sitl-hover.toml"),
    ),
    file(
        "x450.toml",
        Kind::Vehicle,
        include_str!("../../config/x450.toml"),
    ),
];

/// The shipped file called `name` (`daemon.toml`).
pub fn get(name: &str) -> Option<&'static File> {
    FILES.iter().find(|f| f.name == name)
}
