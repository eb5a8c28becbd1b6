//! `dualcam calibrate`: the command line of `dualcam_calibrate` (a camera's intrinsics from
//! views of a board, its pose from one view of a board at a known place, and reading either
//! YAML format back).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use dualcam_calibrate::{
    Collect, Detector, Dictionary, Target, calibrate, camera_pose, collect_views, first_view,
    read_intrinsics, rig_section, rigid_of, section_name, update_rig, write_opencv_yaml,
    write_ros_yaml,
};
use dualcam_model::camera::CameraId;
use dualcam_runtime::args::CameraArg;

/// Arguments of `dualcam calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[command(subcommand)]
    pub what: What,
}

/// What to calibrate.
#[derive(Debug, Subcommand)]
pub enum What {
    /// The intrinsics from views of a chessboard.
    Intrinsics(IntrinsicsArgs),
    /// The camera's pose from one view of a board at a known place.
    Pose(PoseArgs),
    /// Read an OpenCV or ROS camera_info YAML file and print (or write) the rig section.
    Show(ShowArgs),
}

/// The board and the camera.
#[derive(Debug, Clone, Args)]
pub struct BoardArgs {
    /// Inner corners of the chessboard, COLSxROWS (a board of 10×7 squares has 9x6).
    #[arg(long, default_value = "9x6", value_parser = parse_board)]
    pub board: (u32, u32),
    /// A ChArUco board instead of a chessboard: its squares, COLSxROWS (OpenCV's
    /// `CharucoBoard`: a marker in each white square; print one with OpenCV's
    /// `create_board` sample or any ChArUco generator of the same dictionary).
    #[arg(long, value_parser = parse_charuco, conflicts_with = "board")]
    pub charuco: Option<(u32, u32)>,
    /// Side of a ChArUco marker, m (default 0.75 × --square).
    #[arg(long, requires = "charuco")]
    pub marker: Option<f64>,
    /// The ChArUco markers' dictionary.
    #[arg(long, value_enum, default_value = "4x4_50")]
    pub dictionary: Dictionary,
    /// Side of a square, m.
    #[arg(long, default_value_t = 0.025)]
    pub square: f64,
    /// The camera: ground or onboard (names the rig section and the output files).
    #[arg(long, value_enum)]
    pub camera: CameraArg,
}

impl BoardArgs {
    fn camera(&self) -> CameraId {
        self.camera.into()
    }

    /// The target these arguments name, checked.
    pub fn target(&self) -> anyhow::Result<Target> {
        if !(self.square.is_finite() && self.square > 0.0) {
            bail!(
                "--square {}: the side of a square in metres, positive",
                self.square
            );
        }
        let Some(squares) = self.charuco else {
            return Ok(Target::Chessboard {
                corners: self.board,
                square: self.square,
            });
        };
        let marker = self.marker.unwrap_or(0.75 * self.square);
        if !(marker.is_finite() && marker > 0.0 && marker < self.square) {
            bail!(
                "--marker {marker}: a ChArUco marker's side in metres, positive and less than the square's {}",
                self.square
            );
        }
        Ok(Target::Charuco {
            squares,
            square: self.square,
            marker,
            dictionary: self.dictionary,
        })
    }
}

/// Arguments of `dualcam calibrate intrinsics`.
#[derive(Debug, Args)]
pub struct IntrinsicsArgs {
    #[command(flatten)]
    pub board: BoardArgs,
    /// Views from a directory of images, a video file, or a V4L2 device (/dev/videoN).
    #[arg(long)]
    pub from: PathBuf,
    /// Most views kept.
    #[arg(long, default_value_t = 40)]
    pub views: usize,
    /// A view is kept when its corners moved at least this far (mean, px) from every view
    /// kept before.
    #[arg(long, default_value_t = 15.0)]
    pub min_move: f64,
    /// A live camera is watched at most this long, s.
    #[arg(long, default_value_t = 120.0)]
    pub seconds: f64,
    /// Views whose RMS reprojection error is above this, px, are dropped (and so is any
    /// view above three times the median).
    #[arg(long, default_value_t = 1.0)]
    pub max_view_error: f64,
    /// Fit k3 too (wide lenses); by default k3 is 0.
    #[arg(long)]
    pub k3: bool,
    /// Directory for CAMERA.yaml (OpenCV) and CAMERA-camera_info.yaml (ROS).
    #[arg(long, short, default_value = "runs/calibration")]
    pub out: PathBuf,
    /// A rig file whose camera section gets the result (edited in place, checked first).
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Arguments of `dualcam calibrate pose`.
#[derive(Debug, Args)]
pub struct PoseArgs {
    #[command(flatten)]
    pub board: BoardArgs,
    /// The view of the board: an image, a video (its first frame where the board is seen),
    /// or a V4L2 device.
    #[arg(long)]
    pub from: PathBuf,
    /// The camera's intrinsics: OpenCV or ROS camera_info YAML, or a rig file (its section).
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Where the board lies in W: x,y,z (m, of its origin) and roll,pitch,yaw (deg, of its
    /// frame: x along its rows of corners, y down its columns, z into it). A chessboard's
    /// origin is its first inner corner (the one whose outer diagonal square is black); a
    /// ChArUco board's is OpenCV's, the outer corner of the black square beside marker 0.
    #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
    pub board_at: [f64; 6],
    /// For the on-board camera: the vehicle's pose in W at the view, x,y,z,roll,pitch,yaw.
    #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
    pub vehicle_at: Option<[f64; 6]>,
    /// A rig file whose camera section gets the pose (edited in place, checked first).
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// Arguments of `dualcam calibrate show`.
#[derive(Debug, Args)]
pub struct ShowArgs {
    /// OpenCV YAML or ROS camera_info YAML.
    pub file: PathBuf,
    /// The camera whose section it is.
    #[arg(long, value_enum)]
    pub camera: CameraArg,
    /// A rig file whose camera section gets it.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// COLSxROWS, each 3 to 64, or an error naming `what` and an example.
fn parse_grid(s: &str, what: &str, example: &str) -> Result<(u32, u32), String> {
    let err = || format!("{what} {s:?}: write them as COLSxROWS, e.g. {example}, each 3 to 64");
    let (c, r) = s.split_once(['x', 'X']).ok_or_else(err)?;
    let (c, r) = (
        c.trim().parse::<u32>().map_err(|_| err())?,
        r.trim().parse::<u32>().map_err(|_| err())?,
    );
    if !(3..=64).contains(&c) || !(3..=64).contains(&r) {
        return Err(err());
    }
    Ok((c, r))
}

fn parse_board(s: &str) -> Result<(u32, u32), String> {
    let (c, r) = parse_grid(s, "the board's inner corners", "9x6")?;
    if c == r {
        return Err(format!(
            "the board's inner corners {s:?}: the two counts must differ, so that the board's orientation is known"
        ));
    }
    Ok((c, r))
}

fn parse_charuco(s: &str) -> Result<(u32, u32), String> {
    parse_grid(s, "the ChArUco board's squares", "7x5")
}

fn parse_pose(s: &str) -> Result<[f64; 6], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("pose {s:?}: write six numbers x,y,z,roll,pitch,yaw (m, deg)"))?;
    let Ok(p) = <[f64; 6]>::try_from(v) else {
        return Err(format!(
            "pose {s:?}: six numbers x,y,z,roll,pitch,yaw (m, deg)"
        ));
    };
    if p.iter().any(|x| !x.is_finite()) {
        return Err(format!("pose {s:?}: the numbers must be finite"));
    }
    Ok(p)
}

/// Runs `dualcam calibrate`.
pub fn run(a: CalibrateArgs) -> anyhow::Result<()> {
    match a.what {
        What::Intrinsics(a) => run_intrinsics(a),
        What::Pose(a) => run_pose(a),
        What::Show(a) => {
            let camera = a.camera.into();
            let k = read_intrinsics(&a.file, camera)?;
            println!("[{}]\n{}", section_name(camera), rig_section(&k));
            if let Some(rig) = &a.rig {
                update_rig(rig, camera, Some(&k), None)?;
                println!("wrote [{}] of {}", section_name(camera), rig.display());
            }
            Ok(())
        }
    }
}

fn run_intrinsics(a: IntrinsicsArgs) -> anyhow::Result<()> {
    let detector = Detector::new(a.board.target()?)?;
    let collect = Collect {
        from: a.from.clone(),
        views: a.views,
        min_move: a.min_move,
        seconds: a.seconds,
    };
    let (views, size, frames) = collect_views(&collect, &detector)?;
    println!(
        "{}: {frames} frames read, {} found and kept in {} views",
        a.from.display(),
        detector.target(),
        views.len()
    );
    let c = calibrate(&views, size, a.max_view_error, a.k3)?;
    let k = &c.intrinsics;
    let sd = c.sigma;
    println!(
        "RMS reprojection error {:.3} px over {} views; fx {:.2} ± {:.2}, fy {:.2} ± {:.2}, cx {:.2} ± {:.2}, cy {:.2} ± {:.2} px; k1 {:.4} ± {:.4}, k2 {:.4}, k3 {:.4} (±: OpenCV's standard deviations)",
        c.rms,
        c.per_view.len(),
        k.fx,
        sd[0],
        k.fy,
        sd[1],
        k.cx,
        sd[2],
        k.cy,
        sd[3],
        k.dist[0],
        sd[4],
        k.dist[1],
        k.dist[4]
    );
    let list: Vec<String> = c
        .per_view
        .iter()
        .map(|(f, e)| format!("{f}:{e:.3}"))
        .collect();
    println!("per view (frame:px): {}", list.join(" "));
    for (f, e) in &c.dropped {
        println!(
            "dropped frame {f}: {e:.3} px, far above the others (a blurred or mis-detected view)"
        );
    }
    println!(
        "corners per cell of the image (8x6):\n{}",
        c.coverage_text()
    );
    let covered = c.covered();
    if covered < 0.6 {
        println!(
            "WARNING: corners fell in only {:.0} % of the image; the distortion is unknown where none fell: show the board near the edges and corners too",
            covered * 100.0
        );
    } else {
        println!(
            "corners fell in {:.0} % of the image's cells",
            covered * 100.0
        );
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let name = a.board.camera().as_str();
    let cv = a.out.join(format!("{name}.yaml"));
    let ros = a.out.join(format!("{name}-camera_info.yaml"));
    write_opencv_yaml(&cv, &c)?;
    write_ros_yaml(&ros, name, k)?;
    println!(
        "wrote {} (OpenCV) and {} (ROS camera_info)",
        cv.display(),
        ros.display()
    );
    println!(
        "the rig file's section:\n[{}]\n{}",
        section_name(a.board.camera()),
        rig_section(k)
    );
    if let Some(rig) = &a.rig {
        update_rig(rig, a.board.camera(), Some(k), None)?;
        println!(
            "wrote [{}] of {}",
            section_name(a.board.camera()),
            rig.display()
        );
    }
    Ok(())
}

fn run_pose(a: PoseArgs) -> anyhow::Result<()> {
    let k = read_intrinsics(&a.intrinsics, a.board.camera())?;
    if a.board.camera() == CameraId::Onboard && a.vehicle_at.is_none() {
        bail!(
            "the on-board camera's mounting needs the vehicle's pose at the view: --vehicle-at x,y,z,roll,pitch,yaw"
        );
    }
    if a.board.camera() == CameraId::Ground && a.vehicle_at.is_some() {
        bail!("--vehicle-at is for the on-board camera; the ground camera's pose is in W");
    }
    let detector = Detector::new(a.board.target()?)?;
    let found = first_view(&a.from, &detector, &a.intrinsics, &k)?;
    let board = rigid_of(&a.board_at);
    let vehicle = a.vehicle_at.as_ref().map(rigid_of);
    let ((r, t), rms) = camera_pose(&found, &k, &board, vehicle.as_ref())?;
    let frame = if vehicle.is_some() { "B" } else { "W" };
    println!(
        "{} found ({} corners); they reproject within {rms:.3} px RMS",
        detector.target(),
        found.corners.len()
    );
    println!(
        "the {} camera in {frame}:\nposition = [{:.5}, {:.5}, {:.5}]",
        a.board.camera().as_str(),
        t.x,
        t.y,
        t.z
    );
    println!(
        "rotation = [[{:.6}, {:.6}, {:.6}], [{:.6}, {:.6}, {:.6}], [{:.6}, {:.6}, {:.6}]]",
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)]
    );
    if rms > 1.0 {
        println!(
            "WARNING: {rms:.2} px is large: are the intrinsics this camera's, and the board flat?"
        );
    }
    if let Some(rig) = &a.rig {
        update_rig(rig, a.board.camera(), None, Some((&r, &t)))?;
        println!(
            "wrote the pose into [{}] of {}",
            section_name(a.board.camera()),
            rig.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boards_and_poses_on_the_command_line_are_checked() {
        assert_eq!(parse_board("9x6"), Ok((9, 6)));
        for bad in ["9", "9x9", "2x6", "ax6"] {
            assert!(parse_board(bad).unwrap_err().contains(bad), "{bad}");
        }
        assert_eq!(parse_charuco("7x5"), Ok((7, 5)));
        assert!(parse_charuco("7x2").unwrap_err().contains("7x2"));
        // a board with more markers than its dictionary holds, a marker wider than its square
        let args = |extra: &[&str]| {
            #[derive(clap::Parser)]
            struct P {
                #[command(flatten)]
                b: BoardArgs,
            }
            let mut v = vec!["p", "--camera", "ground"];
            v.extend_from_slice(extra);
            <P as clap::Parser>::try_parse_from(v).map(|p| p.b)
        };
        let big = args(&["--charuco", "12x10"]).unwrap().target().unwrap();
        let e = Detector::new(big).err().unwrap().to_string();
        assert!(
            e.contains("60 markers") && e.contains("--dictionary"),
            "{e}"
        );
        let e = args(&["--charuco", "7x5", "--marker", "0.03"])
            .unwrap()
            .target()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--marker 0.03"), "{e}");
        assert!(args(&["--charuco", "7x5", "--board", "9x6"]).is_err());
        assert!(
            args(&["--marker", "0.02"]).is_err(),
            "--marker needs --charuco"
        );
        assert_eq!(parse_pose("1,2,3,0,0,90").unwrap()[5], 90.0);
        assert!(parse_pose("1,2,3").unwrap_err().contains("six numbers"));
        assert!(parse_pose("1,2,3,0,0,inf").unwrap_err().contains("finite"));
    }
}
