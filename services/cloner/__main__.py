from services.cloner.service import main

main()
