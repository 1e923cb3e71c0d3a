from parceldata.cli import main

raise SystemExit(main())
