//! Tracking on a `StreamFrames` stream: one [`Tracker`] per stream, made from the stream's
//! first message and fed each answered set's world objects in the order the sets came. It
//! lives as long as the stream, bounded by its `max_tracks`.

use crate::engine::track::{EgoMotion, Track, TrackState, Tracker, TrackerConfig};
use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::convert::{point, sources};
use crate::server::grpc::pb;
use crate::server::service::FrameSetResult;

/// What a set's request says about tracking.
#[derive(Debug, Clone, Default)]
pub struct TrackInput {
    pub tracking: Option<pb::Tracking>,
    pub timestamp_ns: i64,
    pub ego: Option<pb::EgoMotion>,
}

impl TrackInput {
    pub fn of(req: &pb::DetectFramesRequest) -> TrackInput {
        TrackInput {
            tracking: req.tracking,
            timestamp_ns: req.timestamp_ns,
            ego: req.ego,
        }
    }
}

/// A stream's tracking: off, or its tracker (decided by the first set).
#[derive(Default)]
pub struct StreamTracks {
    started: bool,
    tracker: Option<Tracker>,
}

fn invalid(msg: impl Into<String>) -> ApiError {
    ApiError::new(ErrorKind::InvalidParameter, msg)
}

/// The defaults, lowered where the client asks.
fn config(t: &pb::Tracking) -> TrackerConfig {
    let d = TrackerConfig::default();
    let pick_u = |v: u32, max: usize| if v == 0 { max } else { (v as usize).min(max) };
    TrackerConfig {
        max_tracks: pick_u(t.max_tracks, d.max_tracks),
        min_hits: pick_u(t.min_hits, d.min_hits as usize) as u32,
        max_coast_s: if t.max_coast_s.is_finite() && t.max_coast_s > 0.0 {
            t.max_coast_s.min(d.max_coast_s)
        } else {
            d.max_coast_s
        },
        ..d
    }
}

fn ego(e: &pb::EgoMotion) -> Result<Option<EgoMotion>, ApiError> {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    Ok(match &e.motion {
        None => None,
        Some(pb::ego_motion::Motion::Twist(t)) => {
            if !finite(&[t.speed_mps, t.yaw_rate_rps]) {
                return Err(invalid("ego.twist must be finite"));
            }
            Some(EgoMotion::Twist {
                speed_mps: t.speed_mps,
                yaw_rate_rps: t.yaw_rate_rps,
            })
        }
        Some(pb::ego_motion::Motion::Pose(p)) => {
            if !finite(&[p.x, p.y, p.yaw]) {
                return Err(invalid("ego.pose must be finite"));
            }
            Some(EgoMotion::Pose {
                x: p.x,
                y: p.y,
                yaw: p.yaw,
            })
        }
    })
}

impl StreamTracks {
    /// Whether this stream tracks (known once its first set has been seen).
    pub fn on(&self) -> bool {
        self.tracker.is_some()
    }

    /// Takes in one answered set; its tracks (none when the stream does not track).
    pub fn apply(
        &mut self,
        input: &TrackInput,
        r: &FrameSetResult,
    ) -> Result<Vec<pb::Track>, ApiError> {
        self.start_if_first(input);
        let Some(tracker) = &mut self.tracker else {
            return Ok(Vec::new());
        };
        let world = r
            .world
            .as_ref()
            .ok_or_else(|| invalid("tracking needs world=true in every set of the stream"))?;
        if input.timestamp_ns <= 0 {
            return Err(invalid(
                "tracking needs timestamp_ns (when the set was captured, ns) in every set",
            ));
        }
        let motion = match &input.ego {
            Some(e) => ego(e)?,
            None => None,
        };
        let tracks = tracker
            .update(input.timestamp_ns, motion, &world.objects)
            .map_err(|e| invalid(e.to_string()))?;
        Ok(tracks.into_iter().map(track).collect())
    }

    /// Sets the stream's tracking from its first set (also when that set failed: a failed set
    /// feeds nothing, and the stream keeps its tracks across it).
    pub fn start_if_first(&mut self, input: &TrackInput) {
        if !self.started {
            self.started = true;
            if let Some(t) = input.tracking.as_ref().filter(|t| t.enabled) {
                self.tracker = Some(Tracker::new(config(t)));
            }
        }
    }
}

fn track(t: Track) -> pb::Track {
    let flat = |c: [[f64; 2]; 2]| vec![c[0][0], c[0][1], c[1][0], c[1][1]];
    pb::Track {
        id: t.id,
        class_name: t.class,
        state: match t.state {
            TrackState::Tentative => pb::TrackState::Tentative,
            TrackState::Confirmed => pb::TrackState::Confirmed,
            TrackState::Lost => pb::TrackState::Lost,
        } as i32,
        position: Some(point(t.position)),
        velocity: Some(point(t.velocity)),
        position_cov: flat(t.position_cov),
        velocity_cov: flat(t.velocity_cov),
        footprint: t.footprint.into_iter().map(point).collect(),
        sources: sources(t.sources),
        score: t.score,
        age_s: t.age_s,
        hits: t.hits,
    }
}
