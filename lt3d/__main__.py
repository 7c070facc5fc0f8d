from lt3d.cli import main

main()
