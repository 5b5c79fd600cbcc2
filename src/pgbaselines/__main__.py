from pgbaselines.cli import main

main()
