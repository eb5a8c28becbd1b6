//! From two cameras to a rig that runs, as docs/hardware.md's "Real cameras" section walks it:
//! `dualcam calibrate` on images of a chessboard drawn with OpenCV by a known camera and on
//! a video of a ChArUco board drawn by another, the
//! camera's pose from a board at a known place, `dualcam colortable --labels` on a video of
//! discs under three lights, and `dualcam up deploy/hardware.toml --dry-run` with the files
//! made, and without them.

use nalgebra::{Matrix3, Rotation3, Vector3};
use opencv::core::Vector;
use rand::{Rng, SeedableRng};

use crate::util::{dry_run, dualcam_stdout, repo, run_to_end};
use dualcam_calibrate::drawn::{Look, chessboard, layout_discs, scene, write_video};
use dualcam_model::camera::Intrinsics;

const BOARD: (u32, u32) = (9, 6);
const SQUARE: f64 = 0.025;

fn truth() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 480,
        fx: 540.0,
        fy: 536.0,
        cx: 316.0,
        cy: 243.5,
        dist: [-0.12, 0.02, 0.0, 0.0, 0.0],
    }
}

fn save(m: &opencv::core::Mat, path: &std::path::Path) {
    assert!(opencv::imgcodecs::imwrite(path.to_str().unwrap(), m, &Vector::new()).unwrap());
}

/// Board poses spread over the image and tilted, the whole board in view.
fn board_views(k: &Intrinsics, dir: &std::path::Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let centre = Vector3::new(
        f64::from(BOARD.0 - 1) * SQUARE / 2.0,
        f64::from(BOARD.1 - 1) * SQUARE / 2.0,
        0.0,
    );
    let mut i = 0;
    while i < n {
        let (u, v) = (rng.gen_range(120.0..520.0), rng.gen_range(100.0..380.0));
        let r = *Rotation3::from_euler_angles(
            rng.gen_range(-0.75..0.75),
            rng.gen_range(-0.75..0.75),
            rng.gen_range(-0.4..0.4),
        )
        .matrix();
        let z = rng.gen_range(0.33..0.6);
        let t = Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0) * z - r * centre;
        let (w, h) = (
            f64::from(BOARD.0 + 1) * SQUARE,
            f64::from(BOARD.1 + 1) * SQUARE,
        );
        let inside =
            [(-2.0, -2.0), (w, -2.0), (w, h), (-2.0, h)]
                .iter()
                .all(|&(x, y): &(f64, f64)| {
                    let (x, y) = (x.max(-2.0 * SQUARE), y.max(-2.0 * SQUARE));
                    k.project(&(r * Vector3::new(x, y, 0.0) + t))
                        .is_some_and(|p| p.x > 8.0 && p.y > 8.0 && p.x < 632.0 && p.y < 472.0)
                });
        if !inside {
            continue;
        }
        let look = Look {
            blur: 0.8,
            noise: 2.0,
            ..Look::even(1.0, 500 + i as u64)
        };
        save(
            &chessboard(k, BOARD, SQUARE, &r, &t, look).unwrap(),
            &dir.join(format!("view{i:02}.png")),
        );
        i += 1;
    }
}

/// The focal lengths and principal point within 0.5 % of the camera's, k1 within 0.01.
fn recovered(camera: &str, got: &Intrinsics, k: &Intrinsics, out: &str) {
    for (name, a, b) in [
        ("fx", got.fx, k.fx),
        ("fy", got.fy, k.fy),
        ("cx", got.cx, k.cx),
        ("cy", got.cy, k.cy),
    ] {
        assert!(
            (a - b).abs() / b < 0.005,
            "{camera} {name} {a} against {b} (0.5 %)\n{out}"
        );
    }
    assert!(
        (got.dist[0] - k.dist[0]).abs() < 0.01,
        "{camera} k1 {}\n{out}",
        got.dist[0]
    );
    println!("{out}");
}

#[test]
fn two_cameras_become_a_calibrated_rig_a_colour_table_and_a_hardware_set_that_passes_its_dry_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let k = truth();
    // the rig: a copy of the simulated one, to be calibrated
    let rig = d.join("rig.toml");
    std::fs::copy(repo().join("deploy/rigs/sim.toml"), &rig).unwrap();
    // 1. intrinsics from a directory of images of the board
    board_views(&k, &d.join("boards"), 28);
    let out = dualcam_stdout(&[
        "calibrate",
        "intrinsics",
        "--camera",
        "ground",
        "--from",
        d.join("boards").to_str().unwrap(),
        "--out",
        d.join("cal").to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
    ]);
    assert!(
        out.contains("RMS reprojection error") && out.contains("corners per cell"),
        "{out}"
    );
    let got = dualcam_model::rig::load(&rig).unwrap().rig.ground;
    recovered("ground", &got, &k, &out);
    // 2. the ROS file it wrote, read back into the on-board section (as for a camera
    // calibrated elsewhere)
    let ros = d.join("cal/ground-camera_info.yaml");
    let shown = dualcam_stdout(&[
        "calibrate",
        "show",
        ros.to_str().unwrap(),
        "--camera",
        "onboard",
        "--rig",
        rig.to_str().unwrap(),
    ]);
    assert!(shown.contains("[onboard-camera]"), "{shown}");
    let onboard = dualcam_model::rig::load(&rig).unwrap().rig.onboard;
    assert!(
        (onboard.fx - got.fx).abs() < 1e-3,
        "{} {}",
        onboard.fx,
        got.fx
    );
    // 2b. the on-board camera (a wider lens) from a video of a ChArUco board, most views
    // with part of the board out of the image
    let wide = Intrinsics {
        fx: 452.0,
        fy: 455.0,
        cx: 322.0,
        cy: 236.0,
        dist: [-0.2, 0.045, 0.0, 0.0, 0.0],
        ..k
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(22);
    let centre = Vector3::new(3.5 * 0.03, 2.5 * 0.03, 0.0);
    let frames: Vec<_> = (0..40)
        .map(|i| {
            let (u, v) = (
                ((i % 6) as f64 + rng.gen_range(0.1..0.9)) / 6.0 * 640.0,
                (((i / 6) % 5) as f64 + rng.gen_range(0.1..0.9)) / 5.0 * 480.0,
            );
            let r = *Rotation3::from_euler_angles(
                rng.gen_range(-0.8..0.8),
                rng.gen_range(-0.8..0.8),
                rng.gen_range(-0.4..0.4),
            )
            .matrix();
            let z = rng.gen_range(0.22..0.4);
            let t = Vector3::new((u - wide.cx) / wide.fx, (v - wide.cy) / wide.fy, 1.0) * z
                - r * centre;
            let look = Look {
                blur: 0.8,
                noise: 2.0,
                ..Look::even(1.0, 700 + i as u64)
            };
            // OpenCV's predefined dictionary 0: 4x4_50
            dualcam_calibrate::drawn::charuco(&wide, (7, 5), 0.03, 0.022, 0, &r, &t, look).unwrap()
        })
        .collect();
    write_video(&d.join("charuco.avi"), &frames).unwrap();
    let out = dualcam_stdout(&[
        "calibrate",
        "intrinsics",
        "--camera",
        "onboard",
        "--charuco",
        "7x5",
        "--square",
        "0.03",
        "--marker",
        "0.022",
        "--from",
        d.join("charuco.avi").to_str().unwrap(),
        "--out",
        d.join("cal").to_str().unwrap(),
        "--rig",
        rig.to_str().unwrap(),
    ]);
    assert!(out.contains("the ChArUco board (7x5 squares"), "{out}");
    let onboard = dualcam_model::rig::load(&rig).unwrap().rig.onboard;
    recovered("on-board", &onboard, &wide, &out);
    // 3. the ground camera's pose from a board held 0.5 m above it, face down
    let cam: (Matrix3<f64>, Vector3<f64>) = (
        *Rotation3::from_euler_angles(0.04, -0.06, 0.3).matrix(),
        Vector3::new(0.002, -0.001, 0.0),
    );
    let board_at = [-0.1, -0.06, 0.5, 0.0, 0.0, 0.0];
    let board_r = *Rotation3::from_euler_angles(0.0, 0.0, 0.0).matrix();
    let board_t = Vector3::new(board_at[0], board_at[1], board_at[2]);
    let r_cw = cam.0.transpose();
    let (r_cb, t_cb) = (r_cw * board_r, r_cw * (board_t - cam.1));
    let view = d.join("pose.png");
    save(
        &chessboard(&k, BOARD, SQUARE, &r_cb, &t_cb, Look::even(1.0, 9)).unwrap(),
        &view,
    );
    let out = dualcam_stdout(&[
        "calibrate",
        "pose",
        "--camera",
        "ground",
        "--from",
        view.to_str().unwrap(),
        "--intrinsics",
        d.join("cal/ground.yaml").to_str().unwrap(),
        "--board-at",
        "-0.1,-0.06,0.5,0,0,0",
        "--rig",
        rig.to_str().unwrap(),
    ]);
    let placed = dualcam_model::rig::load(&rig).unwrap().rig.ground_in_world;
    let off = (placed.translation - cam.1).norm();
    let angle = Rotation3::from_matrix(&(placed.rotation.transpose() * cam.0))
        .angle()
        .to_degrees();
    assert!(off < 0.004 && angle < 0.4, "{off} m, {angle}°\n{out}");
    // the rig file kept its comments and its other sections
    let text = std::fs::read_to_string(&rig).unwrap();
    assert!(text.contains("[[blobs.blob]]") && text.contains("# the paper's parameters"));
    // 4. a colour table from a video of the discs under three lights, labelled
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let layout = dualcam_model::camera::Layout::paper();
    let mut frames = Vec::new();
    let mut labels = String::new();
    for (n, gain) in [0.6, 1.0, 1.5].into_iter().enumerate() {
        let discs = layout_discs(&[20.0; 6], &mut rng);
        frames.push(scene(&discs, Look::even(gain, 40 + n as u64)).unwrap());
        for disc in &discs {
            labels += &format!(
                "[[label]]\nclass = \"{}\"\nfile = \"footage.avi\"\nframe = {n}\ncircle = [{:.1}, {:.1}, 11]\n\n",
                layout.blobs[disc.class as usize].name, disc.x, disc.y
            );
        }
    }
    write_video(&d.join("footage.avi"), &frames).unwrap();
    std::fs::write(d.join("labels.toml"), labels).unwrap();
    let table = d.join("hardware.txt");
    let out = dualcam_stdout(&[
        "colortable",
        "--labels",
        d.join("labels.toml").to_str().unwrap(),
        "--out",
        table.to_str().unwrap(),
    ]);
    assert!(
        out.contains("filled by interpolation") && !out.contains("HOLES"),
        "{out}"
    );
    assert_eq!(
        dualcam_tracker::table::ColorTable::load(&table)
            .unwrap()
            .classes
            .len(),
        6
    );
    // a label outside its frame is refused, naming the file and the label
    std::fs::write(
        d.join("bad.toml"),
        "[[label]]\nclass = \"red\"\nfile = \"footage.avi\"\nframe = 1\nrect = [630, 470, 20, 20]\n",
    )
    .unwrap();
    let (code, err) = run_to_end(
        "dualcam",
        &[
            "colortable",
            "--labels",
            d.join("bad.toml").to_str().unwrap(),
            "-o",
            d.join("no.txt").to_str().unwrap(),
        ],
    );
    assert_eq!(code, Some(1));
    assert!(
        err.contains("bad.toml label 1 (red)") && err.contains("outside the 640x480 frame"),
        "{err}"
    );
    assert!(!d.join("no.txt").exists());
    // 5. the hardware set: with the user's files missing, the dry run says how to make them
    let manifest = std::fs::read_to_string(repo().join("deploy/hardware.toml")).unwrap();
    let mine = repo().join("deploy/rigs/hardware.toml").exists()
        || repo().join("deploy/colors/hardware.txt").exists();
    if !mine {
        let (ok, _, err) = dry_run(&repo().join("deploy/hardware.toml"));
        assert!(!ok);
        assert!(
            err.contains("rig file deploy/rigs/hardware.toml does not exist")
                && err.contains("dualcam calibrate"),
            "{err}"
        );
    }
    let with_table = manifest.replace("deploy/colors/hardware.txt", table.to_str().unwrap());
    let (ok, _, err) = {
        let without_rig = d.join("no-rig.toml");
        std::fs::write(
            &without_rig,
            with_table
                .replace("deploy/rigs/hardware.toml", "deploy/rigs/sim.toml")
                .replace(
                    table.to_str().unwrap(),
                    d.join("missing.txt").to_str().unwrap(),
                ),
        )
        .unwrap();
        dry_run(&without_rig)
    };
    assert!(!ok);
    assert!(
        err.contains("missing.txt does not exist") && err.contains("dualcam colortable --labels"),
        "{err}"
    );
    let ours = d.join("hardware.toml");
    std::fs::write(
        &ours,
        with_table.replace("deploy/rigs/hardware.toml", rig.to_str().unwrap()),
    )
    .unwrap();
    let (ok, out, err) = dry_run(&ours);
    assert!(ok, "{err}");
    assert!(
        out.contains("start order") && out.contains("camera-onboard"),
        "{out}"
    );
}
