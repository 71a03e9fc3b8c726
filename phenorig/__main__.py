from phenorig.cli import main

raise SystemExit(main())
