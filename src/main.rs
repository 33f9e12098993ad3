fn main() {
    let (s, t) = stylenet::demo::demo_pair();
    println!("{} {}", s.triangle_count(), t.triangle_count());
}
