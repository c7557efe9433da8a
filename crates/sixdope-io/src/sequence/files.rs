//! [`FileSequence`]: the one [`Sequence`] implementation behind every reader. Each dataset reader
//! only resolves, at open time, which files make up each frame (and reads the small text/JSON/
//! pickle metadata eagerly, so malformed metadata fails at open); images are decoded lazily in
//! [`Sequence::frame`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use sixdope_geom::{Image, ObjectInCamera, PinholeCamera};

use crate::IoError;
use crate::image_io::{read_depth_ho3d, read_depth_u16, read_mask, read_rgb};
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
