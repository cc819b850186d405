//! `serve --tiles`: the tiling of frames whose request does not choose one, for every model
//! or per model (`2x1`, `polygon24=2x1,box=2x1`, `2x1,ellipse=none`; docs/tiles.md).
//!
//! Per model because one grid does not suit every graph: on distractor-only streets the
//! bundled ellipse graph raises 0.058 confident false alarms per frame untiled and 0.125 with
//! 2x1, while polygon24 stays at 0.071 and finds 0.35 of the street people instead of 0.27.

use std::collections::BTreeMap;
use std::fmt;

use crate::engine::tiles::Tiling;

/// The most `NAME=GRID` entries one `--tiles` may hold (a flag, not a database).
const MAX_ENTRIES: usize = 64;

/// The server's tiling defaults: one for every model, and overrides by model name.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TileDefaults {
    all: Option<Tiling>,
    models: BTreeMap<String, Option<Tiling>>,
}

impl TileDefaults {
    /// Every model tiled so (`None`: untiled).
    pub fn all(t: Option<Tiling>) -> Self {
        TileDefaults {
            all: t,
            models: BTreeMap::new(),
        }
    }

    /// Reads `--tiles`: comma-separated entries, each `GRID` (every model without an entry of
    /// its own; at most one) or `NAME=GRID`, where GRID is COLSxROWS or `none`. Empty: untiled.
    pub fn parse(s: &str) -> Result<Self, String> {
        let mut out = TileDefaults::default();
        let mut seen_all = false;
        let entries: Vec<&str> = s.split(',').map(str::trim).collect();
        if entries.len() > MAX_ENTRIES {
            return Err(format!("{} entries, at most {MAX_ENTRIES}", entries.len()));
        }
        if entries.len() > 1 && entries.iter().any(|e| e.is_empty()) {
            return Err(format!("an empty entry in {s:?}"));
        }
        for e in entries {
            match e.split_once('=') {
                None => {
                    if seen_all {
                        return Err(format!(
                            "two grids for every model ({e:?} after another); name the model of one: NAME={e}"
                        ));
                    }
                    seen_all = true;
                    out.all = Tiling::parse_or_none(e).map_err(|x| x.to_string())?;
                }
                Some((name, grid)) => {
                    let name = name.trim();
                    if name.is_empty() || name.len() > 128 || name.contains(char::is_whitespace) {
                        return Err(format!(
                            "{e:?}: a model name before '=' (1 to 128 characters, no spaces)"
                        ));
                    }
                    let t = Tiling::parse_or_none(grid).map_err(|x| format!("{name}: {x}"))?;
                    if out.models.insert(name.to_string(), t).is_some() {
                        return Err(format!("model {name} named twice"));
                    }
                }
            }
        }
        Ok(out)
    }

    /// The tiling of `model`'s frames whose request does not choose.
    pub fn for_model(&self, model: &str) -> Option<Tiling> {
        self.models.get(model).copied().unwrap_or(self.all)
    }

    /// `model`'s default as a request would write it: COLSxROWS or `none`.
    pub fn shown_for(&self, model: &str) -> String {
        shown(self.for_model(model))
    }

    /// Every grid named, with what it is for (`every model` or a model's name).
    pub fn grids(&self) -> impl Iterator<Item = (&str, Tiling)> {
        self.all.map(|t| ("every model", t)).into_iter().chain(
            self.models
                .iter()
                .filter_map(|(n, t)| t.map(|t| (n.as_str(), t))),
        )
    }

    /// The model names that have an entry of their own.
    pub fn named(&self) -> impl Iterator<Item = &str> {
        self.models.keys().map(String::as_str)
    }
}

/// A grid or `none`, as `tiles` is written.
fn shown(t: Option<Tiling>) -> String {
    t.map_or_else(|| "none".to_string(), |t| t.to_string())
}

impl fmt::Display for TileDefaults {
    /// As `--tiles` reads it back: `none`, `2x1`, `2x1,ellipse=none`, `polygon24=2x1`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The grid for every model is written unless it is `none` beside named entries.
        let all = (self.all.is_some() || self.models.is_empty()).then(|| shown(self.all));
        let named = self
            .models
            .iter()
            .map(|(n, t)| format!("{n}={}", shown(*t)));
        let parts: Vec<String> = all.into_iter().chain(named).collect();
        f.write_str(&parts.join(","))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(c: u32, r: u32) -> Option<Tiling> {
        Some(Tiling::new(c, r).unwrap())
    }

    #[test]
    fn one_grid_for_all_or_per_model() {
        assert_eq!(TileDefaults::parse("").unwrap(), TileDefaults::default());
        assert_eq!(
            TileDefaults::parse("none").unwrap(),
            TileDefaults::default()
        );
        let d = TileDefaults::parse("2x1").unwrap();
        assert_eq!(d.for_model("anything"), t(2, 1));
        let d = TileDefaults::parse(" 2x1 , ellipse=none,box=2X2").unwrap();
        assert_eq!(d.for_model("polygon24"), t(2, 1));
        assert_eq!(d.for_model("ellipse"), None);
        assert_eq!(d.for_model("box"), t(2, 2));
        assert_eq!(d.to_string(), "2x1,box=2x2,ellipse=none");
        let d = TileDefaults::parse("polygon24=2x1").unwrap();
        assert_eq!(d.for_model("polygon24"), t(2, 1));
        assert_eq!(d.for_model("box"), None);
        assert_eq!(d.to_string(), "polygon24=2x1");
        assert_eq!(TileDefaults::parse(&d.to_string()).unwrap(), d);
        let grids: Vec<_> = TileDefaults::parse("3x1,box=2x2,ellipse=none")
            .unwrap()
            .grids()
            .map(|(n, t)| format!("{n}:{t}"))
            .collect();
        assert_eq!(grids, ["every model:3x1", "box:2x2"]);
    }

    #[test]
    fn bad_entries_are_named() {
        for (s, needle) in [
            ("2x1,3x1", "two grids for every model"),
            ("box=2x1,box=none", "model box named twice"),
            ("=2x1", "a model name before '='"),
            ("my model=2x1", "a model name before '='"),
            ("box=big", "box: tiles must be COLSxROWS"),
            ("box=1x1", "at least two windows"),
            ("2x1,,box=none", "an empty entry"),
            ("2x1,", "an empty entry"),
        ] {
            let e = TileDefaults::parse(s).unwrap_err();
            assert!(e.contains(needle), "{s}: {e}");
        }
        let many = (0..65)
            .map(|i| format!("m{i}=2x1"))
            .collect::<Vec<_>>()
            .join(",");
        assert!(
            TileDefaults::parse(&many)
                .unwrap_err()
                .contains("at most 64")
        );
    }
}
