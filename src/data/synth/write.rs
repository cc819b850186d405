//! A whole dataset on disk: images, instance-id masks, calibration files and one COCO JSON.

use std::path::{Path, PathBuf};

use crate::data::DataError;
use crate::data::coco::{
    CocoAnnotation, CocoCategory, CocoFile, CocoImage, CocoInfo, CocoSequence, Pose,
};
use crate::data::synth::look::{Sensor, Style};
use crate::data::synth::render::{rays, render, render_moved, render_street, rig, thetas};
use crate::data::synth::scene::{Object, Rng, hash, scene_objects};
use crate::data::synth::sequence::Sequence;
use crate::data::synth::street::{People, street_parking_scene, street_scene};
use crate::geometry::camera::{Calibration, Vec3};
use crate::geometry::mask::Rle;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutFormat {
    Jpeg,
    Png,
}

pub struct SynthOptions {
    pub out: PathBuf,
    pub scenario: Scenario,
    pub scenes: u64,
    /// `Scenario::Sequence`: frame sets per sequence and their rate.
    pub frames: u64,
    pub fps: f64,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub format: OutFormat,
    /// The looks, one drawn per scene (seeded); `[Classic]` is the original world.
    pub styles: Vec<Style>,
    /// The street styles' figure for people ([`People::Simple`] by default).
    pub people: People,
    pub progress: bool,
}

/// What the scenes show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scenario {
    /// Vehicles and pedestrians anywhere around the car ([`scene_objects`]).
    Street,
    /// The paper's parking case: a free slot between two parked cars beside the car
    /// ([`crate::data::synth::parking::parking_scene`]); the slots go into annotations.json.
    Parking,
    /// The street styles' world with nothing to detect: buildings, poles, trees, bicycles and
    /// the rest only (a detector's false alarms, counted by `eval detections`).
    Distractors,
    /// Moving scenes ([`crate::data::synth::sequence`]): `frames` scenes per sequence at
    /// `fps`, with each object's track id and velocity, and the ego car's motion.
    Sequence,
}

impl Scenario {
    pub fn as_str(self) -> &'static str {
        match self {
            Scenario::Street => "street",
            Scenario::Parking => "parking",
            Scenario::Distractors => "distractors",
            Scenario::Sequence => "sequence",
        }
    }
}

fn coco_slot(
    scene: u64,
    slot: crate::data::synth::parking::ParkingSlot,
) -> crate::data::coco::CocoSlot {
    crate::data::coco::CocoSlot {
        scene,
        corners: slot.corners,
        width_m: slot.width_m,
        distance_m: slot.distance_m,
    }
}

/// Renders the dataset; returns scenes per second.
pub fn synthesize(opts: &SynthOptions) -> Result<f64, DataError> {
    let rig = rig(opts.width, opts.height)?;
    for sub in ["images", "masks", "calibration"] {
        std::fs::create_dir_all(opts.out.join(sub))
            .map_err(|e| format!("{}: {e}", opts.out.join(sub).display()))?;
    }
    for cam in &rig {
        let text = serde_json::to_string_pretty(cam).map_err(|e| e.to_string())?;
        write(
            &opts
                .out
                .join("calibration")
                .join(format!("{}.json", cam.name)),
            text.as_bytes(),
        )?;
    }
    if opts.styles.is_empty() {
        return Err("--style names no style".to_string().into());
    }
    if opts.styles.contains(&Style::Classic)
        && (opts.styles.len() > 1 || opts.scenario == Scenario::Distractors)
    {
        return Err(
            "--style classic is the original world alone: not with other styles or --scenario distractors"
                .to_string()
                .into(),
        );
    }
    if opts.people != People::Simple && opts.styles.contains(&Style::Classic) {
        return Err(
            "--people detailed is drawn in the street styles only: not with --style classic"
                .to_string()
                .into(),
        );
    }
    if opts.scenario == Scenario::Sequence && opts.styles != [Style::Classic] {
        return Err("--scenario sequence is drawn in the classic style only"
            .to_string()
            .into());
    }
    if opts.scenario == Scenario::Sequence
        && !(opts.frames >= 1 && opts.fps.is_finite() && opts.fps > 0.0 && opts.fps <= 1000.0)
    {
        return Err(format!(
            "--frames {} --fps {}: want at least 1 frame and a rate in (0, 1000]",
            opts.frames, opts.fps
        )
        .into());
    }
    let rays: Vec<Vec<Vec3>> = rig.iter().map(rays).collect();
    let thetas: Vec<Vec<f64>> = if opts.styles == [Style::Classic] {
        Vec::new()
    } else {
        rig.iter().map(thetas).collect()
    };
    let bar = if opts.progress {
        indicatif::ProgressBar::new(opts.scenes)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} scenes {per_sec} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = std::time::Instant::now();
    let mut coco = Coco::default();
    let mut slots = Vec::new();
    let mut sequences = Vec::new();
    if opts.scenario == Scenario::Sequence {
        sequences = render_sequences(opts, &rig, &rays, &mut coco, &bar)?;
    }
    // The other scenarios: one independent scene each.
    let single = if opts.scenario == Scenario::Sequence {
        0
    } else {
        opts.scenes
    };
    for scene in 0..single {
        if opts.styles != [Style::Classic] {
            let pick = (hash(opts.seed, scene, 0x5717) * opts.styles.len() as f64) as usize;
            let style = opts.styles[pick.min(opts.styles.len() - 1)];
            let street = if opts.scenario == Scenario::Parking {
                let (street, slot) = street_parking_scene(opts.seed, scene, style, opts.people);
                slots.push(coco_slot(scene, slot));
                street
            } else {
                street_scene(
                    opts.seed,
                    scene,
                    style,
                    opts.scenario == Scenario::Distractors,
                    opts.people,
                )
            };
            let mut rng = Rng::new(opts.seed ^ 0xE60, scene);
            let ego = [
                [0.88, 0.88, 0.87],
                [0.05, 0.05, 0.06],
                [0.38, 0.39, 0.41],
                [0.08, 0.16, 0.45],
            ][(rng.next() % 4) as usize];
            for (ci, cam) in rig.iter().enumerate() {
                let sensor = Sensor::new(&mut rng, style);
                let (rgb, ids) = render_street(
                    cam,
                    &rays[ci],
                    &thetas[ci],
                    &street,
                    &sensor,
                    ego,
                    opts.seed.wrapping_mul(1_000_003) ^ (scene * 4 + ci as u64),
                );
                coco.add_image(
                    opts,
                    cam,
                    rgb,
                    ids,
                    &street.objects,
                    scene,
                    sensor.jpeg_quality,
                )?;
            }
            bar.inc(1);
            continue;
        }
        let objects = match opts.scenario {
            Scenario::Street | Scenario::Distractors | Scenario::Sequence => {
                scene_objects(opts.seed, scene)
            }
            Scenario::Parking => {
                let (objects, slot) = crate::data::synth::parking::parking_scene(opts.seed, scene);
                slots.push(coco_slot(scene, slot));
                objects
            }
        };
        for (ci, cam) in rig.iter().enumerate() {
            coco.add_view(opts, cam, &rays[ci], &objects, scene, ci as u64)?;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let elapsed = t0.elapsed().as_secs_f64();
    let coco = CocoFile {
        info: Some(CocoInfo {
            description: Some("fisheyedet synthetic surround-view fisheye scenes".into()),
            seed: Some(opts.seed),
            scenes: Some(opts.scenes),
            generator: Some(concat!("fisheyedet ", env!("CARGO_PKG_VERSION")).into()),
            scenario: Some(opts.scenario.as_str().into()),
            slots: (opts.scenario == Scenario::Parking).then_some(slots),
            styles: (opts.styles != [Style::Classic])
                .then(|| opts.styles.iter().map(|s| s.name().to_string()).collect()),
            people: (opts.people == People::Detailed).then(|| "detailed".into()),
            sequences: (opts.scenario == Scenario::Sequence).then_some(sequences),
        }),
        images: coco.images,
        annotations: coco.annotations,
        categories: [(1, "vehicle"), (2, "pedestrian")]
            .map(|(id, name)| CocoCategory {
                id,
                name: name.into(),
            })
            .into(),
    };
    let text = serde_json::to_vec(&coco).map_err(|e| e.to_string())?;
    write(&opts.out.join("annotations.json"), &text)?;
    Ok(opts.scenes as f64 / elapsed.max(1e-9))
}

/// The COCO lists, one camera view at a time.
#[derive(Default)]
struct Coco {
    images: Vec<CocoImage>,
    annotations: Vec<CocoAnnotation>,
}

impl Coco {
    /// Renders one camera's view of a scene, writes its image and mask, and lists them.
    fn add_view(
        &mut self,
        opts: &SynthOptions,
        cam: &Calibration,
        rays: &[Vec3],
        objects: &[Object],
        scene: u64,
        ci: u64,
    ) -> Result<(), DataError> {
        let (rgb, ids) = render(cam, rays, objects, scene, ci);
        self.add_image(opts, cam, rgb, ids, objects, scene, 0)
    }

    /// Writes one camera's image (JPEG at `quality`, 0: the encoder's default) and mask, and
    /// lists them with the annotations of `objects` it shows.
    #[allow(clippy::too_many_arguments)]
    fn add_image(
        &mut self,
        opts: &SynthOptions,
        cam: &Calibration,
        rgb: Vec<u8>,
        ids: Vec<u16>,
        objects: &[Object],
        scene: u64,
        quality: u8,
    ) -> Result<(), DataError> {
        let (w, h) = (cam.intrinsic.width, cam.intrinsic.height);
        let stem = format!("{scene:05}_{}", cam.name);
        let ext = if opts.format == OutFormat::Jpeg {
            "jpg"
        } else {
            "png"
        };
        let file = format!("images/{stem}.{ext}");
        let img = image::RgbImage::from_raw(w, h, rgb).ok_or("image buffer size")?;
        if opts.format == OutFormat::Jpeg && quality > 0 {
            let f =
                std::fs::File::create(opts.out.join(&file)).map_err(|e| format!("{file}: {e}"))?;
            image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(f), quality)
                .encode_image(&img)
                .map_err(|e| format!("{file}: {e}"))?;
        } else {
            img.save(opts.out.join(&file))
                .map_err(|e| format!("{file}: {e}"))?;
        }
        let image_id = self.images.len() as u64 + 1;
        self.images.push(CocoImage {
            id: image_id,
            file_name: file,
            width: w,
            height: h,
            camera: Some(cam.name.clone()),
            scene: Some(scene),
            sequence: None,
            timestamp_ns: None,
            ego_pose: None,
            mask_file: Some(format!("masks/{stem}.png")),
            calibration_file: None,
        });
        // Box and area of every instance in one pass over the mask.
        let mut stats = vec![(u32::MAX, u32::MAX, 0u32, 0u32, 0u64); objects.len() + 1];
        for (k, &v) in ids.iter().enumerate() {
            let (x, y) = ((k as u32) % w, (k as u32) / w);
            let st = &mut stats[v as usize];
            *st = (st.0.min(x), st.1.min(y), st.2.max(x), st.3.max(y), st.4 + 1);
        }
        for obj in objects {
            let (x0, y0, x1, y1, area) = stats[obj.id as usize];
            if area == 0 {
                continue;
            }
            let rle = Rle::from_fn(w, h, |x, y| ids[(y * w + x) as usize] == obj.id).to_coco();
            self.annotations.push(CocoAnnotation {
                id: self.annotations.len() as u64 + 1,
                image_id,
                category_id: obj.category as u64,
                segmentation: rle.into(),
                iscrowd: 0,
                area: Some(area.into()),
                bbox: Some([x0, y0, x1 - x0 + 1, y1 - y0 + 1].map(Into::into)),
                object_id: Some(obj.id),
                pose: Some(Pose {
                    centre: obj.centre,
                    size: obj.size,
                    yaw_deg: obj.yaw.to_degrees(),
                }),
                track_id: None,
                velocity: None,
            });
        }
        let mask = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, ids)
            .ok_or("mask buffer size")?;
        mask.save(opts.out.join(format!("masks/{stem}.png")))
            .map_err(|e| format!("mask {stem}: {e}"))?;
        Ok(())
    }
}

/// Renders `opts.scenes` frame sets as sequences of `opts.frames`; returns the sequences.
fn render_sequences(
    opts: &SynthOptions,
    rig: &[Calibration],
    rays: &[Vec<Vec3>],
    coco: &mut Coco,
    bar: &indicatif::ProgressBar,
) -> Result<Vec<CocoSequence>, DataError> {
    let times: Vec<f64> = (0..opts.frames).map(|k| k as f64 / opts.fps).collect();
    let mut out = Vec::new();
    let mut scene = 0;
    while scene < opts.scenes {
        let index = out.len() as u64;
        let seq = Sequence::new(opts.seed, index, &times);
        let frames = opts.frames.min(opts.scenes - scene);
        out.push(CocoSequence {
            sequence: index,
            first_scene: scene,
            frames,
            fps: opts.fps,
            ego_speed_mps: seq.ego.speed_mps,
            ego_yaw_rate_rps: seq.ego.yaw_rate_rps,
        });
        for &t in &times[..frames as usize] {
            let placed = seq.at(t);
            let objects: Vec<Object> = placed.iter().map(|p| p.object.clone()).collect();
            let pose = seq.ego.pose(t);
            for (ci, cam) in rig.iter().enumerate() {
                let first = coco.annotations.len();
                let (rgb, ids) = render_moved(cam, &rays[ci], &objects, scene, ci as u64, pose);
                coco.add_image(opts, cam, rgb, ids, &objects, scene, 0)?;
                if let Some(img) = coco.images.last_mut() {
                    img.sequence = Some(index);
                    img.timestamp_ns = Some((t * 1e9).round() as i64);
                    img.ego_pose = Some(pose);
                }
                for a in &mut coco.annotations[first..] {
                    let Some(p) = placed.iter().find(|p| Some(p.object.id) == a.object_id) else {
                        continue;
                    };
                    a.track_id = Some(index * 1000 + p.object.id as u64);
                    a.velocity = Some(p.velocity);
                }
            }
            scene += 1;
            bar.inc(1);
        }
    }
    Ok(out)
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    std::fs::write(path, bytes).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}
