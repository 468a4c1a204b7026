//! Looking at rendered pages the way a person would: headless Chromium screenshots with the
//! page's console messages, and a check that every image a page references exists and
//! decodes.
//!
//! Used by the browser test and by `haulm demo --screenshots DIR` (the README's screenshots
//! under `reports/`). Chromium is found as `$HAULM_CHROMIUM`, else `chromium`,
//! `chromium-browser` or `google-chrome` on `PATH`. It runs with a throw-away profile, no
//! network services and no GPU; console messages are read from its log on stderr
//! (`INFO:CONSOLE` lines).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::{Error, Result};

/// How long one page may take to load and shoot.
const TIMEOUT: Duration = Duration::from_secs(90);

/// The Chromium binary, if one is installed.
pub fn find_chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("HAULM_CHROMIUM") {
        let p = PathBuf::from(p);
        return p.exists().then_some(p);
    }
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |d| d.join(name)))
        .find(|p| p.is_file())
}

/// A scratch directory for one browser run (profile and screenshot), removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Scratch> {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!(
            "haulm-browser-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        Ok(Scratch(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// What Chromium saw on one page.
#[derive(Debug, Clone)]
pub struct Shot {
    /// Console messages (errors, warnings, logs) the page produced.
    pub console: Vec<String>,
    /// The screenshot, cropped below the last row of content.
    pub png: Vec<u8>,
    /// Its size in pixels.
    pub size: (u32, u32),
    /// The DOM after loading, serialised (what the browser made of the page).
    pub dom: String,
}

/// The `file://` URL of an absolute path, percent-encoded (RFC 3986: every byte outside
/// the unreserved set and `/`), so a path with `#`, `%`, `?` or spaces names that file and
/// not a fragment or a query of another.
pub fn file_url(path: &Path) -> String {
    use std::fmt::Write as _;
    let mut url = String::from("file://");
    for &b in path.to_string_lossy().as_bytes() {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            url.push(b as char);
        } else {
            let _ = write!(url, "%{b:02X}");
        }
    }
    url
}

/// Open `page` in headless Chromium at `width`×`height` CSS px, return its console messages
/// and a screenshot with the empty page background below the content cropped off.
pub fn screenshot(chromium: &Path, page: &Path, width: u32, height: u32) -> Result<Shot> {
    let page = page.canonicalize().map_err(|e| Error::io(page, e))?;
    let scratch = Scratch::new()?;
    let shot = scratch.0.join("shot.png");
    let profile = scratch.0.join("profile");
    let url = file_url(&page);
    let mut child = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--window-size={width},{height}"))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(&url)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| Error::io(chromium, e))?;
    // Read both pipes on threads so a chatty browser cannot fill one and stall.
    fn drain<R: std::io::Read + Send + 'static>(
        pipe: Option<R>,
    ) -> std::thread::JoinHandle<String> {
        std::thread::spawn(move || {
            let mut s = String::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_string(&mut s);
            }
            s
        })
    }
    let reader = drain(child.stderr.take());
    let dom_reader = drain(child.stdout.take());
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().map_err(|e| Error::io(chromium, e))? {
            break st;
        }
        if start.elapsed() > TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            return Err(Error::Other(format!(
                "{}: chromium did not finish within {} s",
                page.display(),
                TIMEOUT.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let log = reader.join().unwrap_or_default();
    let dom = dom_reader.join().unwrap_or_default();
    if !status.success() {
        return Err(Error::Other(format!(
            "{}: chromium exited with {status}: {}",
            page.display(),
            log.lines().rev().take(5).collect::<Vec<_>>().join(" | ")
        )));
    }
    let console = log
        .lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(|l| l.split_once("] ").map(|(_, m)| m).unwrap_or(l).to_string())
        .collect();
    let bytes = std::fs::read(&shot).map_err(|e| Error::io(&shot, e))?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| {
            Error::Other(format!(
                "{}: screenshot does not decode: {e}",
                page.display()
            ))
        })?
        .to_rgb8();
    let img = crop_background(img);
    let size = (img.width(), img.height());
    let png = super::charts::encode_png(size.0, size.1, img.as_raw(), "screenshot")?;
    Ok(Shot {
        console,
        png,
        size,
        dom,
    })
}

/// One screenshot of each page type of the report in `report_dir` — `index.png`,
/// `plot.png` (the first flagged plot, else the first plot) and `calibration.png` — written
/// to `out_dir`, each checked for console errors and missing images first. Returns the
/// files written with what the browser saw.
pub fn screenshots(
    chromium: &Path,
    report_dir: &Path,
    summary: &super::RenderSummary,
    out_dir: &Path,
) -> Result<Vec<(PathBuf, Shot)>> {
    let plot_page = summary
        .flagged
        .first()
        .and_then(|(id, _)| {
            summary.pages.iter().find(|p| {
                p.file_stem().and_then(|s| s.to_str()) == Some(super::html::file_stem(id).as_str())
            })
        })
        .or_else(|| {
            summary
                .pages
                .iter()
                .find(|p| p.parent().is_some_and(|d| d.ends_with("plots")))
        })
        .cloned();
    let mut pages = vec![
        ("index.png", report_dir.join("index.html")),
        ("calibration.png", report_dir.join("calibration.html")),
    ];
    if let Some(p) = plot_page {
        pages.insert(1, ("plot.png", p));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let mut written = Vec::new();
    for (name, page) in pages {
        check_images(&page)?;
        let shot = screenshot(chromium, &page, 1280, 6000)?;
        if !shot.console.is_empty() {
            return Err(Error::Other(format!(
                "{}: console messages: {}",
                page.display(),
                shot.console.join(" | ")
            )));
        }
        let path = out_dir.join(name);
        std::fs::write(&path, &shot.png).map_err(|e| Error::io(&path, e))?;
        written.push((path, shot));
    }
    Ok(written)
}

/// Cut the rows below the content that only repeat the bottom row (the page background),
/// keeping a 24 px margin.
fn crop_background(img: image::RgbImage) -> image::RgbImage {
    let (w, h) = img.dimensions();
    if h == 0 {
        return img;
    }
    let bg = *img.get_pixel(0, h - 1);
    let last = (0..h)
        .rev()
        .find(|&y| (0..w).any(|x| *img.get_pixel(x, y) != bg))
        .unwrap_or(0);
    let keep = (last + 24).min(h);
    image::imageops::crop_imm(&img, 0, 0, w, keep.max(1)).to_image()
}

/// The `src` of every `<img>` in `html` (our pages only: double-quoted, escaped).
pub fn image_sources(html: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = html;
    while let Some(i) = rest.find("<img ") {
        rest = &rest[i + 5..];
        let end = rest.find('>').unwrap_or(rest.len());
        if let Some(s) = rest[..end].find("src=\"") {
            let v = &rest[s + 5..end];
            if let Some(q) = v.find('"') {
                out.push(v[..q].replace("&amp;", "&").replace("&quot;", "\""));
            }
        }
    }
    out
}

/// Check that every image `page` references exists beside it and decodes; returns them.
pub fn check_images(page: &Path) -> Result<Vec<PathBuf>> {
    let html = std::fs::read_to_string(page).map_err(|e| Error::io(page, e))?;
    let dir = page.parent().unwrap_or(Path::new("."));
    image_sources(&html)
        .into_iter()
        .map(|src| {
            let p = dir.join(&src);
            let bytes = std::fs::read(&p).map_err(|e| Error::io(&p, e))?;
            image::load_from_memory(&bytes).map_err(|e| {
                Error::Other(format!(
                    "{}: image {src} does not decode: {e}",
                    page.display()
                ))
            })?;
            Ok(p)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_image_sources() {
        let h = r#"<p><img src="img/a.png" alt="x"> <img alt="y" src="../img/b&amp;c.png" width="3"></p>"#;
        assert_eq!(image_sources(h), vec!["img/a.png", "../img/b&c.png"]);
        assert!(image_sources("<p>no images</p>").is_empty());
    }

    #[test]
    fn crops_only_trailing_background() {
        let mut img = image::RgbImage::from_pixel(10, 200, image::Rgb([250, 250, 250]));
        img.put_pixel(3, 50, image::Rgb([0, 0, 0]));
        let c = crop_background(img);
        assert_eq!(c.height(), 74);
    }

    #[test]
    fn missing_image_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("tmp");
        let page = dir.path().join("p.html");
        std::fs::write(&page, r#"<img src="gone.png">"#).expect("write");
        let e = check_images(&page).expect_err("missing");
        assert!(e.to_string().contains("gone.png"), "{e}");
        std::fs::write(dir.path().join("gone.png"), b"not a png").expect("write");
        let e = check_images(&page).expect_err("undecodable");
        assert!(e.to_string().contains("does not decode"), "{e}");
    }

    #[test]
    fn file_urls_are_percent_encoded() {
        assert_eq!(
            file_url(Path::new("/tmp/a b/#1 100%/ø.html")),
            "file:///tmp/a%20b/%231%20100%25/%C3%B8.html"
        );
    }
}
