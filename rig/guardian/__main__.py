from rig.guardian.process import main

raise SystemExit(main())
