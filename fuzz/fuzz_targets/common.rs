// Shared checks: a parsed cloud is consistent and its BEV is a valid class image.
use l2rsi_core::lidar::{bev_from_points, BevParams, LabelLut, LidarError, ParsedCloud};

pub fn check(res: Result<ParsedCloud, LidarError>) {
    match res {
        Ok(p) => {
            assert_eq!(p.cloud.xyz.len(), p.cloud.labels.len());
            assert!(p.cloud.xyz.iter().flatten().all(|v| v.is_finite()));
            let params = BevParams::with_px(32);
            let (img, st) =
                bev_from_points(&p.cloud, 0.5, &LabelLut::default(), &params).expect("valid params");
            assert_eq!(img.data.len(), 32 * 32);
            assert!(img.data.iter().all(|&v| v < 5));
            assert_eq!(
                st.kept + st.ignored_class + st.out_of_square + st.z_filtered + st.non_finite,
                st.points_in
            );
        }
        Err(e) => {
            // Every error renders to a message and a code.
            assert!(!e.to_string().is_empty() && !e.code().is_empty());
        }
    }
}
