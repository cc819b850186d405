//! The evaluations' reports as the Markdown tables `fisheyedet eval` prints.

use std::fmt::Write;

use crate::eval::detections::{DetectionReport, PAPER_TABLE_II};
use crate::eval::{PAPER_UPPER_BOUND, UpperBound};

/// Table II: AP per category and mAP, for each scoring and interpolation, and the paper's row.
pub fn detections_table(r: &DetectionReport, categories: &[&String]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: {} images, {} instances, {} predictions; AP at IoU {}",
        r.representation, r.images, r.instances, r.predictions, r.iou_threshold
    );
    let _ = write!(out, "| metric | AP |");
    for c in categories {
        let _ = write!(out, " {c} |");
    }
    let _ = writeln!(out, " mAP |");
    let _ = writeln!(out, "|---|---|{}---|", "---|".repeat(categories.len()));
    for (metric, label) in [
        ("rep_vs_rep", "representation vs representation"),
        ("rep_vs_instance", "representation vs instance"),
        ("bbox", "axis box vs instance box"),
    ] {
        for (interp, ilabel) in [
            ("voc_all_point", "VOC all-point"),
            ("coco_101_point", "COCO 101-point"),
        ] {
            let row = &r.ap[metric][interp];
            let _ = write!(out, "| {label} | {ilabel} |");
            for c in categories {
                let _ = match row.per_category.get(*c) {
                    Some(v) => write!(out, " {v:.4} |"),
                    None => write!(out, " – |"),
                };
            }
            let _ = writeln!(out, " {:.4} |", row.mean);
        }
    }
    let fa = &r.false_alarms;
    let _ = writeln!(
        out,
        "false alarms (score ≥ {}, box IoU < {} with every object of the class): {} ({:.3} per frame)",
        fa.score_threshold, fa.iou, fa.count, fa.per_frame
    );
    let f = &r.found;
    let _ = write!(
        out,
        "found (a detection of the class with score ≥ {} and box IoU ≥ {}):",
        f.score_threshold, f.iou
    );
    for (name, row) in &f.per_category {
        let _ = write!(
            out,
            " {name} {:.3} ({} of {})",
            row.recall, row.found, row.objects
        );
    }
    let _ = writeln!(out);
    for (name, row) in &f.per_category {
        let _ = write!(out, "  {name} by box height:");
        for h in &row.by_height {
            let span = match h.max_px {
                Some(max) => format!("{}-{max} px", h.min_px),
                None => format!("≥ {} px", h.min_px),
            };
            match h.recall {
                Some(r) => write!(out, " {span} {r:.3} ({} of {})", h.found, h.objects),
                None => write!(out, " {span} none"),
            }
            .ok();
        }
        let _ = writeln!(out);
    }
    if let Some((_, rr, ri)) = PAPER_TABLE_II
        .iter()
        .find(|(k, _, _)| *k == r.representation)
    {
        let _ = writeln!(
            out,
            "paper Table II ({}; its data, interpolation unstated): rep vs rep {:.4}/{:.4}/{:.4}, rep vs instance {:.4}/{:.4}/{:.4} (vehicle/pedestrian/mAP)",
            r.representation, rr[0], rr[1], rr[2], ri[0], ri[1], ri[2]
        );
    }
    out
}

/// Table I: mean IoU of each representation's fit, overall and per category, beside the paper's.
pub fn upper_bound_table(r: &UpperBound) -> String {
    let mut out = String::new();
    let cats: Vec<&String> = r.by_category.keys().collect();
    let _ = write!(
        out,
        "| representation | mean IoU ({} instances) |",
        r.instances
    );
    for c in &cats {
        let _ = write!(out, " {c} |");
    }
    let _ = writeln!(out, " paper (Table I) |");
    let _ = writeln!(out, "|---|---|{}---|", "---|".repeat(cats.len()));
    let mut names: Vec<&String> = r.mean_iou.keys().collect();
    let order = |n: &str| match n {
        "box" => 0,
        "rotated_box" => 1,
        "ellipse" => 2,
        p => {
            3 + p
                .trim_start_matches("polygon_")
                .parse::<usize>()
                .unwrap_or(0)
        }
    };
    names.sort_by_key(|n| order(n));
    for n in names {
        let _ = write!(out, "| {n} | {:.3} |", r.mean_iou[n]);
        for c in &cats {
            let v = r.by_category[*c].get(n).copied().unwrap_or(f64::NAN);
            let _ = write!(out, " {v:.3} |");
        }
        let paper = PAPER_UPPER_BOUND
            .iter()
            .find(|(k, _)| k == n)
            .map_or("–".to_string(), |(_, v)| format!("{v:.3}"));
        let _ = writeln!(out, " {paper} |");
    }
    out
}

/// `eval ground` as a table.
pub fn ground_table(r: &crate::eval::ground::GroundReport) -> String {
    let m = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.2}"));
    let mut out = format!("ground footprints of {} ({} images)\n", r.source, r.images);
    out += "distance from camera | matched | median error (m) | p90 (m) | median range error (m) | median off footprint (m)\n";
    for b in &r.contact_error {
        out += &format!(
            "{:>4.0}–{:<3.0} m           | {:>7} | {:>16} | {:>7} | {:>22} | {:>24}\n",
            b.from_m,
            b.to_m,
            b.matched,
            m(b.median_m),
            m(b.p90_m),
            m(b.median_range_error_m),
            m(b.median_off_footprint_m)
        );
    }
    out += &format!(
        "recall within 10 m: {:.3} of {} objects\nwithin 10 m of the car: false occupancy {:.3}, missed occupancy {:.3}\n",
        r.recall_within_10m, r.objects_within_10m, r.false_occupancy_10m, r.missed_occupancy_10m
    );
    if let Some(p) = &r.parking {
        out += &format!(
            "parking: the free slot has room for the car in {} of {} scenes ({:.3}); {:.3} of its area marked occupied\n",
            p.reported_free, p.scenes, p.rate, p.mean_occupied_share
        );
    }
    out
}
