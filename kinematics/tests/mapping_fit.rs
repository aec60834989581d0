//! The fit of equation (5) reaches (a) ≥ 99 % and beats the paper's preset on (b). Prints
//! both quality numbers for both mappings (run with `--nocapture` to see them).

use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::mapping::fit::{fit, quality, FitConfig, Workspaces};
use teleop_kinematics::mapping::WorkspaceMapping;

/// Smaller clouds than the defaults, for the second arm.
fn small() -> FitConfig {
    FitConfig {
        master_samples: 1200,
        slave_samples: 120_000,
        slave_voxel_m: 0.06,
        master_volume_samples: 40_000,
        master_voxel_mm: 8.0,
        ik_iterations: 200,
        ..FitConfig::default()
    }
}

#[test]
fn fitted_mapping_is_reachable_and_larger_than_the_paper_preset() {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    // The full-size clouds (the crate is optimised in the test profile).
    let cfg = FitConfig::default();
    let t = std::time::Instant::now();
    let ws = Workspaces::new(&arm, &cfg);
    println!("clouds {:?}", t.elapsed());
    let paper = quality(&ws, &arm, &WorkspaceMapping::paper_left(), &cfg);
    println!("paper quality {:?}", t.elapsed());
    let fitted = fit(&ws, &arm, &cfg);
    println!("fit {:?}", t.elapsed());
    println!(
        "paper preset: reachable {:.2} %, usable {:.3} m³ ({:.1} % of the slave workspace)",
        100.0 * paper.reachable_fraction,
        paper.usable_volume_m3,
        100.0 * paper.usable_fraction_of_slave
    );
    println!(
        "fitted {:?}: reachable {:.2} %, usable {:.3} m³ ({:.1} % of the slave workspace)",
        fitted.mapping,
        100.0 * fitted.quality.reachable_fraction,
        fitted.quality.usable_volume_m3,
        100.0 * fitted.quality.usable_fraction_of_slave
    );
    assert!(fitted.quality.reachable_fraction >= 0.99, "{fitted:?}");
    assert!(fitted.quality.usable_volume_m3 > paper.usable_volume_m3);
    assert!(fitted.mapping.validate().is_ok());
    // The preset is this fit's result.
    let preset = WorkspaceMapping::fitted_left();
    assert!((fitted.mapping.delta_rad - preset.delta_rad).abs() < 1e-9);
    assert!((fitted.mapping.scale_m_per_mm - preset.scale_m_per_mm).norm() < 1e-12);
    assert!((fitted.mapping.translation_m - preset.translation_m).norm() < 1e-9);
    // The fit lands near the paper's scale (≈4 mm of slave per mm of master), turned about the
    // mount's yaw.
    for s in fitted.mapping.scale_m_per_mm.iter() {
        assert!(*s > 0.002 && *s < 0.008, "{s}");
    }
}

#[test]
fn fit_works_for_the_right_arm_too() {
    let arm = baxter_arm(Side::Right, BaxterLengths::Paper);
    let cfg = FitConfig {
        master_samples: 400,
        slave_samples: 60_000,
        master_volume_samples: 10_000,
        ..small()
    };
    let ws = Workspaces::new(&arm, &cfg);
    let fitted = fit(&ws, &arm, &cfg);
    assert!(fitted.quality.reachable_fraction >= 0.99, "{fitted:?}");
    // Its targets are on Baxter's right.
    let centre = fitted
        .mapping
        .master_to_slave(&nalgebra::Point3::new(130.0, 0.0, -100.0));
    assert!(centre.y < 0.0, "{centre}");
}

#[test]
fn right_arm_preset_is_the_fit_on_the_default_clouds() {
    let arm = baxter_arm(Side::Right, BaxterLengths::Paper);
    let cfg = FitConfig::default();
    let fitted = fit(&Workspaces::new(&arm, &cfg), &arm, &cfg);
    let preset = WorkspaceMapping::fitted_right();
    assert!(fitted.quality.reachable_fraction >= 0.99, "{fitted:?}");
    assert!((fitted.mapping.delta_rad - preset.delta_rad).abs() < 1e-9);
    assert!((fitted.mapping.scale_m_per_mm - preset.scale_m_per_mm).norm() < 1e-12);
    assert!((fitted.mapping.translation_m - preset.translation_m).norm() < 1e-9);
}
