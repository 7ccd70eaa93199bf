fn main() {
    println!("checkup");
}
