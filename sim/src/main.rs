fn main() -> anyhow::Result<()> {
    sim::cli::main()
}
