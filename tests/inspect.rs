//! `mot inspect` on a valid dataset and on corrupted variants.

use std::fs;
use std::process::ExitCode;

use clap::Parser;
use motfront::fixture::write_tiny_dataset;

fn inspect(path: &std::path::Path) -> anyhow::Result<ExitCode> {
    mot::run(mot::Cli::try_parse_from([
        "mot",
        "inspect",
        path.to_str().unwrap_or_default(),
    ])?)
}

#[test]
fn inspect_accepts_a_valid_dataset_and_a_single_scene() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    write_tiny_dataset(tmp.path(), 2, 3)?;
    assert_eq!(inspect(tmp.path())?, ExitCode::SUCCESS);
    assert_eq!(inspect(&tmp.path().join("scene_00001"))?, ExitCode::SUCCESS);
    Ok(())
}

#[test]
fn inspect_fails_on_each_corruption() -> anyhow::Result<()> {
    type Corrupt = fn(&std::path::Path) -> std::io::Result<()>;
    let cases: [(&str, Corrupt); 6] = [
        ("missing rgb", |s| fs::remove_file(s.join("rgb/0001.png"))),
        ("truncated exr", |s| {
            let b = fs::read(s.join("depth/0000.exr"))?;
            fs::write(s.join("depth/0000.exr"), &b[..40])
        }),
        ("bad json", |s| {
            fs::write(s.join("scene.json"), b"{\"format_version\": \"one\"}")
        }),
        ("no scene.json", |s| fs::remove_file(s.join("scene.json"))),
        ("missing voxels", |s| {
            fs::remove_file(s.join("voxels/1.npy"))
        }),
        ("empty voxel grid", |s| {
            motfront::io::SceneDir::new(s)
                .write_voxels(1, &motfront::VoxelGrid::default())
                .map_err(std::io::Error::other)
        }),
    ];
    for (what, corrupt) in cases {
        let tmp = tempfile::tempdir()?;
        write_tiny_dataset(tmp.path(), 2, 2)?;
        corrupt(&tmp.path().join("scene_00000"))?;
        assert_eq!(inspect(tmp.path())?, ExitCode::FAILURE, "{what}");
        let rep = motfront::validate::inspect(tmp.path());
        assert_eq!(
            (rep.scenes, rep.valid_scenes, rep.problems.len()),
            (2, 1, 1),
            "{what}: {rep}"
        );
        assert!(
            rep.problems[0].scene.ends_with("scene_00000"),
            "{what}: {rep}"
        );
        if what == "empty voxel grid" {
            assert!(
                rep.problems[0].message.contains("has no occupied voxel"),
                "{rep}"
            );
        }
    }
    Ok(())
}

#[test]
fn inspect_fails_on_an_empty_folder() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    assert_eq!(inspect(tmp.path())?, ExitCode::FAILURE);
    Ok(())
}
