from planner.bench.report import main

raise SystemExit(main())
