//! [`FileSequence`]: the one [`Sequence`] implementation behind every reader. Each dataset reader
//! only resolves, at open time, which files make up each frame (and reads the small text/JSON/
//! pickle metadata eagerly, so malformed metadata fails at open); images are decoded lazily in
//! [`Sequence::frame`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera};

use crate::IoError;
use crate::image_io::{read_depth_ho3d, read_depth_u16, read_mask, read_rgb};
use crate::pose::read_pose_dir;
use crate::sequence::{Format, Frame, Sequence};

/// How a depth image stores distances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthEncoding {
    /// Single-channel 16-bit PNG; metres = value * `metres_per_unit` (0.001 for millimetres).
    U16 {
        /// Metres per stored unit.
        metres_per_unit: f32,
    },
    /// HO3D: RGB PNG with metres = (R + 256 G) * [`crate::image_io::HO3D_DEPTH_SCALE`].
    Ho3d,
}

/// The files and metadata of one frame.
#[derive(Debug, Clone)]
pub struct FrameFiles {
    /// Stem shared by the frame's files.
    pub stem: String,
    /// Colour image.
    pub rgb: PathBuf,
    /// Depth image.
    pub depth: PathBuf,
    /// How `depth` encodes metres.
    pub depth_encoding: DepthEncoding,
    /// Object mask, if any for this frame.
    pub mask: Option<PathBuf>,
    /// Intrinsics of this frame.
    pub camera: PinholeCamera,
    /// Ground-truth object-in-camera pose, if known.
    pub gt_pose: Option<ObjectInCamera>,
}

/// A sequence of frames stored as image files.
#[derive(Debug, Clone)]
pub struct FileSequence {
    /// Name (the folder name, plus the object for multi-object layouts).
    pub name: String,
    /// Layout it was read from.
    pub format: Format,
    /// Frames in order.
    pub frames: Vec<FrameFiles>,
}

impl FileSequence {
    /// Builds a sequence; it must have at least one frame.
    pub fn new(name: String, format: Format, frames: Vec<FrameFiles>) -> Result<Self, IoError> {
        if frames.is_empty() {
            return Err(IoError::Invalid(format!("sequence {name} has no frames")));
        }
        Ok(Self {
            name,
            format,
            frames,
        })
    }
}

fn check_size<T>(
    path: &Path,
    img: &Image<T>,
    want: (usize, usize),
    what: &str,
) -> Result<(), IoError> {
    if img.size() != want {
        return Err(IoError::Image {
            path: path.to_path_buf(),
            reason: format!(
                "is {}x{} but {what} is {}x{}",
                img.width(),
                img.height(),
                want.0,
                want.1
            ),
        });
    }
    Ok(())
}

impl Sequence for FileSequence {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn len(&self) -> usize {
        self.frames.len()
    }

    fn stem(&self, i: usize) -> Option<&str> {
        self.frames.get(i).map(|f| f.stem.as_str())
    }

    fn camera(&self) -> PinholeCamera {
        // `new` guarantees at least one frame.
        self.frames[0].camera
    }

    fn gt_pose(&self, i: usize) -> Option<ObjectInCamera> {
        self.frames.get(i).and_then(|f| f.gt_pose)
    }

    fn frame(&self, i: usize) -> Result<Frame, IoError> {
        let f = self.frames.get(i).ok_or_else(|| {
            IoError::Invalid(format!(
                "frame {i} is past the end of {} ({} frames)",
                self.name,
                self.frames.len()
            ))
        })?;
        let cam_size = (f.camera.width, f.camera.height);
        // Colour and depth decode independently: do them on two threads (about halves latency).
        let (rgb, depth) = std::thread::scope(|s| {
            let depth = s.spawn(|| match f.depth_encoding {
                DepthEncoding::U16 { metres_per_unit } => read_depth_u16(&f.depth, metres_per_unit),
                DepthEncoding::Ho3d => read_depth_ho3d(&f.depth),
            });
            let rgb = read_rgb(&f.rgb);
            let depth = depth.join().unwrap_or_else(|_| {
                Err(IoError::Image {
                    path: f.depth.clone(),
                    reason: "decoder panicked".into(),
                })
            });
            (rgb, depth)
        });
        let (rgb, depth) = (rgb?, depth?);
        check_size(
            &f.rgb,
            &rgb,
            cam_size,
            "the camera (size of the first rgb image)",
        )?;
        check_size(&f.depth, &depth, rgb.size(), "its rgb image")?;
        let mask = match &f.mask {
            Some(p) => {
                let m = read_mask(p)?;
                check_size(p, &m, rgb.size(), "its rgb image")?;
                Some(m)
            }
            None => None,
        };
        Ok(Frame {
            index: i,
            stem: f.stem.clone(),
            rgb,
            depth,
            mask,
            camera: f.camera,
            gt_pose: f.gt_pose,
        })
    }
}

/// Resolves a user-given folder: as given when it exists (or is absolute), else relative to the
/// sequence folder (so `--masks masks_first_frame` works from anywhere).
pub fn resolve_dir(seq_dir: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() || p.exists() {
        return p.to_path_buf();
    }
    let inner = seq_dir.join(p);
    if inner.exists() {
        inner
    } else {
        p.to_path_buf()
    }
}

/// A required sub-folder of a sequence, or an error naming it.
pub fn require_dir(dir: &Path, what: &str) -> Result<PathBuf, IoError> {
    if dir.is_dir() {
        Ok(dir.to_path_buf())
    } else {
        Err(IoError::Missing {
            path: dir.to_path_buf(),
            hint: format!(" (expected the {what} folder)"),
        })
    }
}

/// Files of `dir` with the given extensions as a stem -> path map; two files with one stem
/// (`a.png` and `a.jpg`) are an error.
pub fn stem_map(
    dir: &Path,
    exts: &[&str],
) -> Result<(Vec<String>, HashMap<String, PathBuf>), IoError> {
    let files = crate::pose::list_files_with_ext(dir, exts)?;
    let mut order = Vec::with_capacity(files.len());
    let mut map = HashMap::with_capacity(files.len());
    for (stem, path) in files {
        if let Some(prev) = map.get(&stem) {
            return Err(IoError::Mismatch(format!(
                "{} and {} share the stem `{stem}`: keep one",
                Path::new(prev).display(),
                path.display()
            )));
        }
        order.push(stem.clone());
        map.insert(stem, path);
    }
    Ok((order, map))
}

/// Masks of a folder attached to frames by stem. A folder holding exactly one file is a
/// first-frame mask: frame 0 gets it whatever its stem, every other frame gets none. Frames
/// without a mask file of their stem get none.
pub fn attach_masks(frames: &mut [FrameFiles], masks_dir: &Path) -> Result<(), IoError> {
    let (order, map) = stem_map(masks_dir, &["png", "jpg", "jpeg", "bmp"])?;
    if order.len() == 1 {
        if let Some(f) = frames.first_mut() {
            f.mask = map.get(&order[0]).cloned();
        }
        return Ok(());
    }
    let mut found = 0;
    for f in frames.iter_mut() {
        f.mask = map.get(&f.stem).cloned();
        found += f.mask.is_some() as usize;
    }
    if found == 0 && !order.is_empty() {
        return Err(IoError::Mismatch(format!(
            "none of the {} masks in {} has the stem of a frame (first mask `{}`, first frame `{}`)",
            order.len(),
            masks_dir.display(),
            order[0],
            frames.first().map(|f| f.stem.as_str()).unwrap_or("")
        )));
    }
    Ok(())
}

/// Ground-truth poses from a folder of 4x4 pose files, one per frame stem. Every frame must
/// have one, and every pose file must belong to one of `all_stems` (the stems of the colour
/// images, frames skipped for lack of depth included): otherwise the counts do not match and
/// the error names the folder and the first stem at fault.
pub fn attach_poses(
    frames: &mut [FrameFiles],
    pose_dir: &Path,
    all_stems: &[String],
) -> Result<(), IoError> {
    let p = require_dir(pose_dir, "pose")?;
    let poses: HashMap<String, ObjectInCamera> = read_pose_dir(&p)?.into_iter().collect();
    if let Some(f) = frames.iter().find(|f| !poses.contains_key(&f.stem)) {
        return Err(IoError::Mismatch(format!(
            "{}: {} pose files for {} frames; frame `{}` ({}) has no pose file",
            p.display(),
            poses.len(),
            frames.len(),
            f.stem,
            f.rgb.display()
        )));
    }
    let known: std::collections::HashSet<&str> = all_stems.iter().map(String::as_str).collect();
    let mut extra: Vec<&String> = poses
        .keys()
        .filter(|s| !known.contains(s.as_str()))
        .collect();
    extra.sort();
    if let Some(s) = extra.first() {
        return Err(IoError::Mismatch(format!(
            "{}: {} pose files for {} rgb images; pose file `{s}.txt` has no rgb image ({} such)",
            p.display(),
            poses.len(),
            all_stems.len(),
            extra.len()
        )));
    }
    for f in frames.iter_mut() {
        f.gt_pose = poses.get(&f.stem).copied();
    }
    Ok(())
}

/// The colour images of `dir/rgb/` paired by stem with the depth images of `dir/depth/`.
#[derive(Debug, Clone)]
pub struct RgbDepth {
    /// Stems of every colour image, sorted (numerically when all are integers).
    pub all_stems: Vec<String>,
    /// `(stem, rgb, depth)` of the colour images that have a depth image, in stem order.
    pub pairs: Vec<(String, PathBuf, PathBuf)>,
}

/// Pairs `dir/rgb/*.{png,jpg}` with `dir/depth/*.png` by stem. A colour image without depth is
/// skipped with one warning line on stderr (naming how many and the first); no pair at all is
/// an error.
pub fn pair_rgb_depth(dir: &Path, name: &str) -> Result<RgbDepth, IoError> {
    let rgb_dir = require_dir(&dir.join("rgb"), "rgb")?;
    let depth_dir = require_dir(&dir.join("depth"), "depth")?;
    let (rgb_order, mut rgb_map) = stem_map(&rgb_dir, &["png", "jpg", "jpeg"])?;
    if rgb_order.is_empty() {
        return Err(IoError::Invalid(format!(
            "{} holds no .png or .jpg image",
            rgb_dir.display()
        )));
    }
    let (_, mut depth_map) = stem_map(&depth_dir, &["png"])?;
    let mut pairs = Vec::with_capacity(rgb_order.len());
    let mut skipped = Vec::new();
    for s in &rgb_order {
        match (rgb_map.remove(s), depth_map.remove(s)) {
            (Some(r), Some(d)) => pairs.push((s.clone(), r, d)),
            _ => skipped.push(s.as_str()),
        }
    }
    if pairs.is_empty() {
        return Err(IoError::Mismatch(format!(
            "no rgb image in {} has a depth image of the same stem in {}",
            rgb_dir.display(),
            depth_dir.display()
        )));
    }
    if let Some(first) = skipped.first() {
        eprintln!(
            "warning: {name}: skipping {} rgb frame(s) without a depth image in {} (first: {first})",
            skipped.len(),
            depth_dir.display()
        );
    }
    Ok(RgbDepth {
        all_stems: rgb_order,
        pairs,
    })
}
