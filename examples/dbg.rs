use moco::body::Skeleton;
fn main() {
    let s = Skeleton::rest();
    let a: Vec<String> = std::env::args().collect();
    let m = moco::motion::retarget::load_bvh_motion(std::path::Path::new(&a[1]), &s)
        .unwrap()
        .resampled(20.0);
    let poses = m.poses(&s);
    for (f, w) in poses.windows(2).enumerate() {
        for (an, b) in [(7usize, 10usize), (8, 11)] {
            let h = w[1].positions[an].z.min(w[1].positions[b].z) - 0.01;
            let sp = (w[1].positions[b] - w[0].positions[b]).truncate().length() * 20.0;
            let sp3 = (w[1].positions[b] - w[0].positions[b]).length() * 20.0;
            if sp < 0.15 {
                println!("{} foot{} h {:.3} sp {:.3} sp3 {:.3}", f + 1, an, h, sp, sp3);
            }
        }
    }
}
